"""Collect the CAI RL runs of examples/cai_ddpg_her.py into benchmarks/results/cai_rl/.

The runs themselves are long and live outside the repository (checkpoints stay out of git)::

    python examples/cai_ddpg_her.py --variant all --logdir $RUNS/cai_rl/FetchPickAndPlace/all/seed0
    python benchmarks/cai_rl_results.py $RUNS/cai_rl

For every run directory found (``<root>/<env>/<variant>/seed<k>/`` with a ``progress.csv``; the
variant folder may carry a suffix, e.g. ``all-release-config``) this copies ``progress.csv``,
``progress.png``, ``config.json`` and ``command.txt`` (and ``summary.json`` of a finished run) to
``benchmarks/results/cai_rl/<env>/<variant>/seed<k>/`` (absolute paths in ``command.txt`` and
``config.json`` rewritten as ``$RUNS/...``, ``$RUNS`` being ``--runs``, by default the root's
parent), draws one overlay PNG per env
(:mod:`torchrl_oc.utils.plot`) and writes ``benchmarks/results/cai_rl/summary.json`` over every
run collected so far (from any root): per run the episodes reached (a run that has not reached its
``--episodes`` is marked partial), the last and best success rates, the first evaluation at or
above 0.6 / 0.9 / 0.95 success, and the wall-clock per training episode
(evaluation included, since ``wall_time_s`` counts it).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from torchrl_oc.cai.ddpg_her import LEGACY_DEFAULTS
from torchrl_oc.cai.multi_seed import first_reaching
from torchrl_oc.utils import ProgressLog
from torchrl_oc.utils.host import host_info
from torchrl_oc.utils.plot import plot_runs

OUT = Path(__file__).resolve().parent / "results" / "cai_rl"
FILES = (
    "progress.csv",
    "progress.png",
    "config.json",
    "command.txt",
    "summary.json",
    "cai_calls.csv",
)
PATH_FILES = ("config.json", "command.txt")  # machine paths in these become $RUNS/...


def copy_run_file(source: Path, dest: Path, runs: Path) -> None:
    """Copy ``source`` to ``dest``, writing ``runs`` (an absolute folder) as ``$RUNS``.

    Examples:
        >>> import tempfile
        >>> tmp = Path(tempfile.mkdtemp())
        >>> _ = (tmp / "command.txt").write_text("python x.py --logdir /home/me/runs/v9/all/seed0")
        >>> copy_run_file(tmp / "command.txt", tmp / "out.txt", Path("/home/me/runs"))
        >>> (tmp / "out.txt").read_text()
        'python x.py --logdir $RUNS/v9/all/seed0'
    """
    if source.name not in PATH_FILES:
        shutil.copy2(source, dest)
        return
    text = source.read_text()
    for prefix in sorted({str(runs), str(runs.resolve())}, key=len, reverse=True):
        text = text.replace(prefix.rstrip("/") + "/", "$RUNS/")
    dest.write_text(text)


def summarize(run_dir: Path) -> dict:
    rows = ProgressLog.read(run_dir / "progress.csv")
    config = json.loads((run_dir / "config.json").read_text())
    target = int(config["episodes"])
    last = rows[-1] if rows else {}
    episodes = int(last.get("episodes", 0))
    summary = {
        "variant": config["variant"],
        "env": config["env"],
        "seed": int(config["seed"]),
        "cai_multiplier": float(config.get("cai_multiplier", -1)),
        "cai_multiplier_initial": float(config.get("cai_multiplier_initial", 8.0)),
        # --cai-precision replaced --cai-bf16 (default True) and --cai-score-bf16
        "cai_precision": config.get(
            "cai_precision", "bf16" if config.get("cai_bf16", "True") == "True" else "fp32"
        ),
        "cai_bf16": config.get("cai_precision") == "bf16"
        if "cai_precision" in config
        else config.get("cai_bf16", "True") == "True",
        "cai_score_bf16": config.get("cai_score_precision") == "bf16"
        if "cai_score_precision" in config
        else config.get("cai_score_bf16", "False") == "True",
        # runs from before these options existed used the shared head and per-episode targets
        "cai_variance_head": config.get("cai_variance_head", LEGACY_DEFAULTS["cai_variance_head"]),
        "target_update": config.get("target_update", LEGACY_DEFAULTS["target_update"]),
        "eval_episodes": int(config.get("eval_episodes", 100)),
        "target_episodes": target,
        "episodes": episodes,
        "partial": episodes < target,
        "last_success_rate": last.get("success_rate"),
        "best_success_rate": max((r["success_rate"] for r in rows), default=None),
        "last_object_moved": last.get("object_moved"),
        "last_object_lifted": last.get("object_lifted"),
        "wall_time_s": last.get("wall_time_s"),
        "s_per_episode": last["wall_time_s"] / episodes if episodes else None,
        "command": (run_dir / "command.txt").read_text().strip()
        if (run_dir / "command.txt").exists()
        else None,
    }
    for level in (0.6, 0.9, 0.95):
        summary[f"episodes_to_{level}"] = first_reaching(rows, level)
    finished = run_dir / "summary.json"
    if finished.exists():
        history = json.loads(finished.read_text()).get("cai_history", [])
        summary["cai_model_steps"] = sum(h["steps"] for h in history)
        summary["cai_train_s"] = sum(h["train_s"] for h in history)
        summary["cai_rescore_s"] = sum(h["rescore_s"] for h in history)
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="folder holding <env>/<variant>/seed<k>/ runs")
    parser.add_argument("--output", type=Path, default=OUT)
    parser.add_argument(
        "--runs",
        type=Path,
        default=None,
        help="the folder written as $RUNS in command.txt / config.json (default: root's parent)",
    )
    args = parser.parse_args()
    runs = sorted(p.parent for p in args.root.glob("*/*/seed*/progress.csv"))
    if not runs:
        sys.exit(f"No runs (<env>/<variant>/seed<k>/progress.csv) under {args.root}.")
    for run in runs:
        if not ProgressLog.read(run / "progress.csv"):
            continue  # started, no evaluation yet
        env, variant, seed = run.parts[-3:]
        dest = args.output / env / variant / seed
        dest.mkdir(parents=True, exist_ok=True)
        runs = (args.runs or args.root.resolve().parent).absolute()
        for name in FILES:
            if (run / name).exists():
                copy_run_file(run / name, dest / name, runs)
    # the summary covers every collected run, from this root and from earlier ones
    summaries = []
    by_env: dict[str, list[Path]] = {}
    for dest in sorted(p.parent for p in args.output.glob("*/*/seed*/progress.csv")):
        summaries.append(summarize(dest))
        by_env.setdefault(dest.parts[-3], []).append(dest)
    for env, dirs in by_env.items():
        plot_runs(dirs, args.output / f"{env}_success.png", title=f"{env}: success rate")
        plot_runs(dirs, args.output / f"{env}_object_moved.png", metric="object_moved", title=env)
    runs = (args.runs or args.root.resolve().parent).absolute()
    root = str(OUT.parents[2]) + "/"  # the checkout: paths inside it relative
    command = "python benchmarks/cai_rl_results.py " + " ".join(
        str(Path(a).resolve()).replace(root, "") if Path(a).exists() else a for a in sys.argv[1:]
    ).replace(str(runs.resolve()), "$RUNS")
    previous = args.output / "summary.json"
    commands = []
    if previous.exists():
        old = json.loads(previous.read_text())
        commands = old.get("commands", [old["command"]] if "command" in old else [])
    result = {"commands": sorted({*commands, command}), "host": host_info(), "runs": summaries}
    (args.output / "summary.json").write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
