"""What an object-discovery report of a slot model (``benchmarks/object_discovery.py``) holds
beside its scores: the targets it is checked on, and the timings of the reports it replaces."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Mapping
from pathlib import Path

__all__ = ["DISCOVERY_TARGETS", "TIMING_KEYS", "latency_history", "targets_met"]

#: target of each score of a slot model: ``(">=" or "<=", value)``
DISCOVERY_TARGETS = {
    "fg_ari": (">=", 0.90),
    "mbo": (">=", 0.70),
    "video_fg_ari": (">=", 0.85),
    "what_reid_present": (">=", 0.95),
    "where_error_px": ("<=", 2.0),
    "latency_ms": ("<=", 5.0),
    "latency_ms_compiled": ("<=", 5.0),  # measured only with --compiled-latency
}
#: what :func:`latency_history` keeps of each earlier report
TIMING_KEYS = (
    "latency_ms",
    "latency_ms_compiled",
    "latency_ms_eager_after",
    "latency_load_average",
    "train_images_per_s_measured",
)


def targets_met(
    scores: Mapping[str, float], targets: Mapping[str, tuple[str, float]] = DISCOVERY_TARGETS
) -> dict[str, dict]:
    """Each target whose score is in ``scores``: the target, the value and whether it is met.

    Examples:
        >>> targets_met({"fg_ari": 0.93, "mbo": 0.5})["mbo"]
        {'target': '>= 0.7', 'value': 0.5, 'met': False}
    """
    out = {}
    for name, (op, value) in targets.items():
        if name not in scores:
            continue
        got = scores[name]
        out[name] = {
            "target": f"{op} {value}",
            "value": got,
            "met": bool(got >= value if op == ">=" else got <= value),
        }
    return out


def latency_history(path: str | Path, key: str) -> list[dict]:
    """The timings of the earlier reports at ``path`` (the same results ``key``), oldest first.

    Latency and throughput depend on the host and its load, unlike the other numbers, so a
    rerun on another machine keeps the earlier figures beside its own: the report's own
    ``latency_history`` plus its :data:`TIMING_KEYS`, dated by its ``"written"`` (else by the
    newest git commit that holds the file as it is; ``None`` outside git).

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "report.json"
        >>> latency_history(path, "pixel_model")  # no earlier report
        []
        >>> report = {"results_key": "pixel_model", "written": "2026-01-02",
        ...           "results": {"pixel_model": {"latency_ms": 9.0, "fg_ari": 0.9}}}
        >>> _ = path.write_text(json.dumps(report))
        >>> latency_history(path, "pixel_model")
        [{'written': '2026-01-02', 'latency_ms': 9.0}]
        >>> latency_history(path, "dinosaur_model")  # another model's timings
        []
    """
    path = Path(path)
    if not path.exists():
        return []
    old = json.loads(path.read_text())
    if old.get("results_key") != key:
        return []
    history = list(old.get("latency_history", []))
    previous = old.get("results", {}).get(key, {})
    if "latency_ms" in previous:
        entry = {k: previous[k] for k in TIMING_KEYS if k in previous}
        history.append({"written": old.get("written") or _commit_date(path), **entry})
    return history


def _commit_date(path: Path) -> str | None:
    """The date of the newest commit holding ``path`` as it is now (for files written before
    ``"written"`` existed); ``None`` outside git or for content never committed."""

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=path.parent, capture_output=True, text=True, check=True
        ).stdout.strip()

    try:
        blob = git("hash-object", path.name)
        for line in git("log", "--format=%h %ad", "--date=short", "--", path.name).splitlines():
            commit, date = line.split()
            if git("rev-parse", f"{commit}:./{path.name}") == blob:
                return date
    except (OSError, subprocess.CalledProcessError):
        return None
    return None
