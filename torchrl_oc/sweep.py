"""Seed sweeps of the example scripts on Ray Tune: one trial per seed, each a resumable run.

Usage::

    python -m torchrl_oc.sweep cai_ddpg_her --seeds 0-4 --max-concurrent 2 -- \\
        --variant all --episodes 3000 --logdir runs/cai/all
    python -m torchrl_oc.sweep cai_ddpg_her --seeds 0-4 --resume -- ...   # continue it

Each trial runs ``examples/<example>.py <example args> --seed k --logdir <logdir>/seed<k>`` (the
logdir made absolute) as a subprocess, and reports every row the run appends to its
``progress.csv`` (one per evaluation) to Tune. A trial whose process fails is retried (up to
``--max-failures`` times) with ``--resume``, so it continues from the run's last checkpoint;
the run's ``progress.csv`` keeps the rows of that checkpoint only, so no row is duplicated.
``--resume`` on the sweep restores the Tune experiment (``<logdir>/tune``) and resumes each
unfinished run the same way. A trial takes 1 CPU, plus ``--num-workers`` for a run whose workers
are local processes (``--collector multi``; a ``--collector ray`` run asks the cluster for its
workers itself, so leave CPUs free for them with ``--max-concurrent``).
Ray joins ``RAY_ADDRESS`` if set, else starts a local cluster (``--num-cpus``, default all).

Without ``--resume`` a sweep refuses a logdir that already holds one of its runs, before
anything is written. Trial logs (each attempt's output) go to ``<logdir>/tune_logs/``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from torchrl_oc.collectors import resolve_collector
from torchrl_oc.collectors.cluster import init_ray, require_ray
from torchrl_oc.utils.progress import ProgressLog

__all__ = ["EXAMPLES", "example_script", "main", "parse_seeds", "run_trial", "trial_cpus"]

#: the example scripts a sweep can run (in the checkout's ``examples/``)
EXAMPLES = ("cai_ddpg_her", "smorl")
_RESERVED = ("--seed", "--resume")


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> ``[0, 1, 2, 3, 4]``; ``"0,3,7"`` and mixtures (``"0-2,9"``) work too.

    Examples:
        >>> parse_seeds("0-4"), parse_seeds("1,5-6")
        ([0, 1, 2, 3, 4], [1, 5, 6])
    """
    seeds: list[int] = []
    try:
        for part in text.split(","):
            lo, sep, hi = part.strip().partition("-")
            seeds += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    except ValueError:
        raise ValueError(f"--seeds {text!r}: give a range 0-4, a list 0,3,7 or both") from None
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise ValueError(f"--seeds {text!r}: give distinct seeds >= 0")
    return seeds


def example_script(name: str) -> Path:
    """The path of ``examples/<name>.py`` next to the installed (editable) package."""
    if name not in EXAMPLES:
        raise ValueError(f"unknown example {name!r}; choose one of {', '.join(EXAMPLES)}")
    path = Path(__file__).resolve().parents[1] / "examples" / f"{name}.py"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path.name} is not next to the package ({path.parent}): run sweeps from a checkout "
            "installed with `pip install -e .[distributed]`."
        )
    return path


def _option(argv: Sequence[str], flag: str) -> str | None:
    for i, arg in enumerate(argv):
        if arg == flag and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith(flag + "="):
            return arg.split("=", 1)[1]
    return None


def _without(argv: Sequence[str], flag: str) -> list[str]:
    out, skip = [], False
    for arg in argv:
        if skip:
            skip = False
        elif arg == flag:
            skip = True
        elif not arg.startswith(flag + "="):
            out.append(arg)
    return out


def trial_cpus(example_args: Sequence[str]) -> int:
    """CPUs a trial reserves: 1, plus ``--num-workers`` when they are local processes
    (``--collector multi``, or ``auto`` with several workers).

    Examples:
        >>> trial_cpus(["--collector", "multi", "--num-workers", "4"]), trial_cpus([])
        (5, 1)
        >>> trial_cpus(["--num-workers", "2"]), trial_cpus(["--collector", "ray", "--num-workers", "8"])
        (3, 1)
    """
    workers = int(_option(example_args, "--num-workers") or 1)
    kind = resolve_collector(_option(example_args, "--collector") or "auto", workers)
    return 1 + (workers if kind == "multi" else 0)


def _report_rows(report, rows: list[dict], done: int, seed: int) -> int:
    for i in range(done, len(rows)):
        report({**rows[i], "seed": seed, "evaluation": i + 1})
    return len(rows)


def run_trial(config: dict[str, Any], report=None) -> dict:
    """One seed's run (a Tune function trainable): run the example, report its progress rows.

    Resumes the run (``--resume``) when this sweep already started it: on a retry after a
    failure, and under a resumed sweep. Raises ``RuntimeError`` when the process fails, which
    makes Tune retry the trial.

    Args:
        config (dict): ``seed``, ``script``, ``args`` (the example arguments), ``logdir`` (the
            sweep's absolute root), ``poll_s``.
        report (callable, optional): where rows go; defaults to ``ray.tune.report``.

    Returns:
        dict: the last row reported (empty if none).
    """
    if report is None:
        from ray import tune

        report = tune.report
    seed, root = int(config["seed"]), Path(config["logdir"])
    run_dir, logs = root / f"seed{seed}", root / "tune_logs"
    logs.mkdir(parents=True, exist_ok=True)
    progress = run_dir / "progress.csv"
    if (run_dir / "summary.json").exists():  # finished: report its rows once more and stop
        rows = ProgressLog.read(progress) if progress.exists() else []
        _report_rows(report, rows[-1:], 0, seed)
        return rows[-1] if rows else {}
    attempts = sorted(logs.glob(f"seed{seed}.attempt*.log"))
    resume = (run_dir / "checkpoint" / "state.pt").exists()
    cmd = [sys.executable, str(config["script"]), *config["args"]]
    cmd += ["--seed", str(seed), "--logdir", str(run_dir)] + (["--resume"] if resume else [])
    env = dict(os.environ)
    if config.get("ray_address"):
        env["RAY_ADDRESS"] = config["ray_address"]
    log_path = logs / f"seed{seed}.attempt{len(attempts)}.log"
    # rows present at a resume were reported by the attempt that wrote them
    done = len(ProgressLog.read(progress)) if resume and progress.exists() else 0
    with log_path.open("w") as log:
        log.write(" ".join(cmd) + "\n")
        log.flush()
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        (logs / f"seed{seed}.pid").write_text(f"{proc.pid}\n")
        try:
            while True:
                rc = proc.poll()
                if progress.exists():
                    rows = ProgressLog.read(progress)
                    done = _report_rows(report, rows, min(done, len(rows)), seed)
                if rc is not None:
                    break
                time.sleep(float(config.get("poll_s", 2.0)))
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    if rc != 0:
        raise RuntimeError(f"seed {seed}: {Path(cmd[1]).name} exited with {rc}; see {log_path}")
    rows = ProgressLog.read(progress) if progress.exists() else []
    return rows[-1] if rows else {}


def _tune_trial(config: dict[str, Any]) -> None:
    run_trial(config)


def parse_args(argv: Sequence[str] | None = None) -> tuple[argparse.Namespace, list[str]]:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--" in argv:
        ours, example_args = argv[: argv.index("--")], argv[argv.index("--") + 1 :]
    else:
        ours, example_args = argv, []
    parser = argparse.ArgumentParser(
        prog="python -m torchrl_oc.sweep", description=__doc__.splitlines()[0]
    )
    parser.add_argument("example", choices=EXAMPLES, help="the example script to sweep")
    parser.add_argument("--seeds", default="0-4", help="seeds: a range 0-4 or a list 0,3,7")
    parser.add_argument(
        "--max-concurrent", type=int, default=0, help="trials at once (0: as the CPUs allow)"
    )
    parser.add_argument("--resume", action="store_true", help="continue an earlier sweep")
    parser.add_argument("--max-failures", type=int, default=3, help="retries of a failed trial")
    parser.add_argument(
        "--num-cpus", type=int, default=0, help="CPUs of a local cluster (0: all of them)"
    )
    parser.add_argument("--poll-s", type=float, default=2.0, help="seconds between reads")
    args = parser.parse_args(ours)
    try:
        args.seeds = parse_seeds(args.seeds)
    except ValueError as err:
        parser.error(str(err))
    for flag in _RESERVED:
        if any(a == flag or a.startswith(flag + "=") for a in example_args):
            parser.error(f"{flag} is the sweep's: remove it from the example arguments")
    if args.max_concurrent < 0 or args.max_failures < 0 or args.num_cpus < 0:
        parser.error("--max-concurrent, --max-failures and --num-cpus must be >= 0")
    logdir = _option(example_args, "--logdir") or f"runs/{args.example}"
    args.logdir = Path(logdir).expanduser().resolve()
    return args, _without(example_args, "--logdir")


def main(argv: Sequence[str] | None = None):
    """Run (or, with ``--resume``, continue) a sweep; returns Tune's ``ResultGrid``."""
    args, example_args = parse_args(argv)
    script = example_script(args.example)
    existing = [s for s in args.seeds if (args.logdir / f"seed{s}" / "config.json").exists()]
    if existing and not args.resume:
        raise SystemExit(
            f"{args.logdir} already holds the runs of seeds {existing}: continue them with "
            "--resume, or give another --logdir."
        )
    cpus = trial_cpus(example_args)
    ray = require_ray()
    if not ray.is_initialized() and not os.environ.get("RAY_ADDRESS"):
        os.environ.setdefault("RAY_worker_niceness", "0")  # trials at the caller's priority
        ray.init(
            num_cpus=max(args.num_cpus or os.cpu_count() or 1, cpus),
            include_dashboard=False,
            logging_level="warning",
        )
    init_ray(cpus)  # the cluster answers and fits one trial
    from ray import tune

    config = {
        "seed": tune.grid_search(args.seeds),
        "script": str(script),
        "args": example_args,
        "logdir": str(args.logdir),
        "poll_s": args.poll_s,
        "ray_address": ray.get_runtime_context().gcs_address,
    }
    trainable = tune.with_resources(_tune_trial, {"cpu": cpus})
    path = args.logdir / "tune"
    if args.resume and tune.Tuner.can_restore(str(path)):
        tuner = tune.Tuner.restore(
            str(path), trainable, resume_errored=True, resume_unfinished=True
        )
    else:
        tuner = tune.Tuner(
            trainable,
            param_space=config,
            tune_config=tune.TuneConfig(max_concurrent_trials=args.max_concurrent or None),
            run_config=tune.RunConfig(
                name="tune",
                storage_path=str(args.logdir),
                failure_config=tune.FailureConfig(max_failures=args.max_failures),
                verbose=1,
            ),
        )
    results = tuner.fit()
    errors = [r.error for r in results if r.error is not None]
    if errors:
        raise SystemExit(f"{len(errors)} of {len(results)} trials failed: {errors[0]}")
    return results


if __name__ == "__main__":
    main()
