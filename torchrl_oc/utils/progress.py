"""A ``progress.csv`` that survives a resume: one row per evaluation, fixed columns."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

__all__ = ["ProgressLog"]


class ProgressLog:
    """Append-only CSV of evaluation rows with fixed columns, rewritten whole on each append.

    Rewriting the small file each time keeps it consistent with a checkpoint: on resume, pass the
    rows saved with the checkpoint (:attr:`rows`) and rows logged after it are dropped.

    Args:
        path (Path): the CSV file.
        columns (sequence of str): the column names, in order.

    Keyword Args:
        rows (list of dict, optional): rows to start from (e.g. from a checkpoint).
        logger (torchrl.record.loggers.Logger, optional): also write each appended row there,
            one scalar per numeric column (:func:`~torchrl_oc.utils.loggers.make_logger`).
        step_column (str, optional): the column that gives the logger's step. Defaults to the
            first column.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> path = Path(tempfile.mkdtemp()) / "progress.csv"
        >>> log = ProgressLog(path, ["episodes", "success_rate"])
        >>> log.append({"episodes": 100, "success_rate": 0.25})
        >>> print(path.read_text().strip())
        episodes,success_rate
        100,0.25
        >>> ProgressLog.read(path)
        [{'episodes': 100.0, 'success_rate': 0.25}]
    """

    def __init__(
        self,
        path: Path,
        columns: Sequence[str],
        *,
        rows: list[dict] | None = None,
        logger=None,
        step_column: str | None = None,
    ):
        self.path = Path(path)
        self.columns = list(columns)
        self.rows: list[dict] = [dict(r) for r in rows] if rows else []
        self.logger = logger
        self.step_column = step_column or self.columns[0]
        if self.step_column not in self.columns:
            raise ValueError(f"step_column {self.step_column!r} is not one of {self.columns}")
        self._write()

    def append(self, row: dict) -> None:
        missing = [c for c in self.columns if c not in row]
        if missing:
            raise KeyError(f"Progress row lacks the columns {missing}.")
        self.rows.append({c: row[c] for c in self.columns})
        self._write()
        if self.logger is not None:
            step = int(row[self.step_column])
            for column in self.columns:
                value = row[column]
                if column != self.step_column and isinstance(value, (int, float)):
                    self.logger.log_scalar(column, float(value), step=step)

    def _write(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self.columns)
            writer.writeheader()
            writer.writerows(self.rows)
        tmp.replace(self.path)

    @staticmethod
    def read(path: Path) -> list[dict[str, float]]:
        """The rows of a progress CSV, values as floats (empty cells as NaN)."""
        with Path(path).open(newline="") as f:
            return [
                {k: float(v) if v not in ("", None) else math.nan for k, v in row.items()}
                for row in csv.DictReader(f)
            ]
