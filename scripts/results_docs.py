"""Write ``docs/results.md`` and the README's results table from ``benchmarks/results/``.

Every figure in the docs comes from this script, never from a hand-typed number::

    python scripts/results_docs.py              # rewrite docs/results.md and the README's table
    python scripts/results_docs.py --check      # exit 1 if either is out of date
    python scripts/results_docs.py --fix-paths  # machine paths in benchmarks/results -> $RUNS/...

A result file that does not exist yet is listed as "not measured yet". Each figure is printed
with the host it ran on, read from the JSON's ``host`` record
(:func:`torchrl_oc.utils.host.host_summary`); results written before that record existed show
what they recorded (processor, threads, load, date), else "host not recorded".
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
README = ROOT / "README.md"
DOCS = ROOT / "docs" / "results.md"
CLAIMS_START, CLAIMS_END = "<!-- claims:start -->", "<!-- claims:end -->"

sys.path.insert(0, str(ROOT))
from torchrl_oc.utils.host import host_summary  # noqa: E402

#: Absolute paths of the machines that ran things, and what they become in committed files:
#: run folders are written relative to ``$RUNS`` (the user's run root, e.g.
#: ``~/torchrl_oc_runs``), scratch folders relative to ``$TMPDIR``, the checkout relative to
#: the repository root.
MACHINE_PATHS = (
    (re.compile(r"(?:/root|/home/[^/\s\"']+|~)/torchrl_oc_runs/"), "$RUNS/"),
    (re.compile(r"/tmp/caiv6\b"), "$RUNS/caiv6"),  # a run root kept in /tmp
    (re.compile(r"/tmp/"), "$TMPDIR/"),
    (re.compile(r"\"/work/main/"), '"'),
    (re.compile(r"\"/work/main\""), '"."'),
)
#: What no committed text file may hold (``tests/test_readme.py`` checks it).
MACHINE_PATH = re.compile(r"(?<![\w.$])(?:/root/|/home/|/tmp/|/Users/|/work/|~/)")


def relative_paths(text: str) -> str:
    """``text`` with the machine paths of :data:`MACHINE_PATHS` replaced.

    >>> relative_paths("--logdir /root/torchrl_oc_runs/cai_rl_v6/FetchPush/her/seed0")
    '--logdir $RUNS/cai_rl_v6/FetchPush/her/seed0'
    >>> relative_paths("--data-cache /tmp/G_cache")
    '--data-cache $TMPDIR/G_cache'
    """
    for pattern, replacement in MACHINE_PATHS:
        text = pattern.sub(replacement, text)
    return text


def committed_text_files(*paths: Path) -> list[Path]:
    """The git-tracked text files under ``paths`` (every file when git is unavailable)."""
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--", *map(str, paths)],
            cwd=ROOT,
            capture_output=True,
            check=True,
        ).stdout.decode()
        files = [ROOT / name for name in listed.split("\0") if name]
    except (OSError, subprocess.CalledProcessError):
        files = [f for p in paths for f in ([p] if p.is_file() else p.rglob("*")) if f.is_file()]
    return [f for f in files if f.exists() and b"\0" not in f.read_bytes()[:8192]]


def _tracked(paths) -> list[Path]:
    """The git-tracked ones of ``paths`` (all of them outside a git checkout), so that the
    docs list the same files here and in a fresh clone."""
    paths = sorted(set(paths))
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--", *map(str, paths)],
            cwd=ROOT,
            capture_output=True,
            check=True,
        ).stdout.decode()
    except (OSError, subprocess.CalledProcessError):
        return paths
    tracked = {ROOT / name for name in listed.split("\0") if name}
    return [p for p in paths if p in tracked]


def fix_paths() -> list[Path]:
    """Rewrite the machine paths in the committed text files under ``benchmarks/results``."""
    changed = []
    for path in committed_text_files(RESULTS):
        text = path.read_text()
        new = relative_paths(text)
        if new != text:
            path.write_text(new)
            changed.append(path)
    return changed


#: The machines of the runs that recorded no host, named by the date
#: ``benchmarks/object_discovery.py`` timed the slot-model training step on each (``written`` in
#: ``object_discovery.json`` or its ``latency_history``), and their run roots (the ``--logdir``
#: folder under ``$RUNS``). Runs under other roots ran on the first machine, where the committed
#: slot encoder was trained. Wall-clock figures compare only within one machine.
RUN_MACHINES = (
    ("2026-12-20", ("cai_rl_v5", "cai_rl_v6", "smorl_v7", "smorl_v8")),
    ("2026-12-21", ("cai_rl_v7", "smorl_v9")),
    ("2026-12-22", ("cai_rl_v8", "smorl_v10")),
)
_RUN_ROOT = re.compile(r"\$RUNS/([^/\s]+)/")


def _run_machine(command: str | None) -> str:
    """``"machine of 2026-12-20"`` (etc.) for a run under one of :data:`RUN_MACHINES`' roots."""
    found = _RUN_ROOT.search(command or "")
    for date, roots in RUN_MACHINES:
        if found and found.group(1) in roots:
            return f"machine of {date}"
    return "first machine"


def _run_host(run: dict) -> str:
    """The host cell of a training run: its ``host`` record, else the machine of its run root."""
    if run.get("host"):
        return host_summary(run["host"])
    return f"not recorded ({_run_machine(run.get('command'))})"


def _host(data: dict) -> str:
    """One line on the host of a results JSON: :func:`host_summary` of its ``host`` record, or
    what an older JSON recorded in ``machine`` (processor, threads, load) and its date."""
    if data.get("host"):
        return host_summary(data["host"])
    machine = data.get("machine") if isinstance(data.get("machine"), dict) else {}
    cpu = machine.get("cpu")  # a CPU model; ``processor`` is mostly the architecture
    parts = []
    if cpu:
        parts.append(str(cpu))
    elif machine.get("processor"):
        parts.append(f"processor {machine['processor']}")
    threads = next(
        (
            d[k]
            for d in (machine, data)
            for k in ("threads", "torch_threads", "default_torch_threads")
            if isinstance(d.get(k), int)
        ),
        None,
    )
    if threads is not None:
        parts.append(f"{threads} thread{'s' if threads != 1 else ''}")
    load = machine.get("load_average", machine.get("load_avg_1min_start"))
    if isinstance(load, list):
        load = load[0] if load else None
    if isinstance(load, (int, float)):
        parts.append(f"load {load:.1f}")
    date = data.get("date") or data.get("written")
    if date:
        parts.append(str(date)[:10])
    if not parts:
        return "host not recorded"
    return ", ".join(parts) + ("" if cpu else "; CPU model not recorded")


def _run(data: dict, key: str = "command") -> str:
    """``"`command` (host: ...)"``: how a result was made and where, printed beside it."""
    host = _host(data)
    shown = host if host == "host not recorded" else "host: " + host
    return f"`{data[key].strip()}` ({shown})"


def _machines_note() -> str:
    """Each machine's speed at the same slot-model training step, for the runs without a host."""
    data = _load("object_discovery.json") or {}
    pixel = data.get("results", {}).get("pixel_model", {})
    timed = {
        e.get("written"): e.get("train_images_per_s_measured")
        for e in data.get("latency_history", [])
    }
    timed[data.get("written")] = pixel.get("train_images_per_s_measured")
    first = pixel.get("train_images_per_s_run")  # the training run, on the first machine
    notes = [
        f"the machine of {date} ran it at {timed[date]:.0f}"
        for date, _ in RUN_MACHINES
        if timed.get(date)
    ]
    if not notes or not first:
        return ""
    return (
        "Runs that recorded no host are named by the machine they ran on (their run root): the "
        f"same slot-model training step ran at {first:.0f} images/s on the first machine, "
        + ", ".join(notes)
        + " (`object_discovery.json`). Compare wall-clock figures only within one machine."
    )


def _latency_history(data: dict) -> str:
    """Earlier timings of the same benchmark (other hosts or loads), oldest first."""
    rows = data.get("latency_history") or []
    if not rows:
        return ""
    parts = [
        f"{_fmt(r.get('latency_ms'), '.1f')} ms eager / "
        f"{_fmt(r.get('latency_ms_compiled'), '.1f')} ms compiled with training timed at "
        f"{_fmt(r.get('train_images_per_s_measured'), '.0f')} images/s "
        f"({r.get('written') or 'undated'}, "
        + (
            f"host: {host_summary(r['host'])})"
            if r.get("host")
            else f"1-min load {_fmt(r.get('latency_load_average'), '.1f')}; host not recorded)"
        )
        for r in rows
    ]
    return (
        " (written " + str(data.get("written") or "undated") + "). Latency depends on the host: "
        "earlier runs of the benchmark measured " + "; ".join(parts)
    )


#: The results files the sections read (the rest are listed under "Other results").
_READ: set[Path] = set()


def _load(name: str) -> dict | None:
    path = RESULTS / name
    _READ.add(path)
    return json.loads(path.read_text()) if path.exists() else None


def _missing(name: str) -> list[str]:
    return [f"_`benchmarks/results/{name}`: not measured yet._", ""]


def influence_detection() -> list[str]:
    data = _load("influence_detection.json")
    if data is None:
        return _missing("influence_detection.json")
    lines = [
        "**Influence detection** (held-out transitions; paper values in parentheses), "
        f"{_run(data)}:",
        "",
        "| env | score | ROC-AUC | AP | best F1 |",
        "|---|---|---|---|---|",
    ]
    for env, result in data["envs"].items():
        paper = result.get("paper_table1_auc_ap_f1", {})
        for score, m in result["metrics"].items():
            ref = paper.get(score)
            cells = [f"{m[k]:.3f}" for k in ("auc", "ap", "f1")]
            if ref:
                cells = [f"{c} ({r:.2f})" for c, r in zip(cells, ref)]
            lines.append(f"| {env} | {score} | " + " | ".join(cells) + " |")
    lines.append("")
    for env, result in data["envs"].items():
        check = result.get("label_validation")
        if check:
            lines.append(
                f"- {env} control labels ({check['episodes']} episodes, {check['transitions']} "
                f"transitions, gate off, tol 0): the smallest non-zero spread of the object's "
                f"next position is {check['min_nonzero_spread_m']:.1e} m (the default `tol` lies "
                f"below it), the largest gripper-object distance of a controlled step "
                f"{check['max_gripper_object_distance_when_spread_nonzero_m']:.3f} m (the "
                "default `gate_distance` lies above it)."
            )
    for env, result in data["envs"].items():
        err = result.get("bf16_vs_fp32_score_abs_error")
        if err:
            lines.append(
                f"- {env}: bf16 scores (same candidate actions) differ from fp32 by "
                f"{err['mean']:.4f} nats on average, {err['max']:.4f} at most "
                f"(mean fp32 score {err['fp32_score_mean']:.3f})."
            )
    return [*lines, ""]


def influence_detection_other_seeds() -> list[str]:
    """CAI metrics of the runs with other seeds (benchmarks/results/influence_detection_seed*/)."""
    lines = []
    for path in sorted(RESULTS.glob("influence_detection_seed*/influence_detection.json")):
        _READ.add(path)
        data = json.loads(path.read_text())
        parts = [
            f"{env} CAI AUC {r['metrics']['cai']['auc']:.3f} / AP {r['metrics']['cai']['ap']:.3f}"
            for env, r in data["envs"].items()
        ]
        lines.append(f"- {_run(data)}: " + "; ".join(parts) + ".")
    return ["Other seeds:", "", *lines, ""] if lines else []


def influence_detection_slots(name: str = "influence_detection_slots.json") -> list[str]:
    """CAI from pixels (``benchmarks/influence_detection_slots.py``): the same CAI on the true
    puck states and on the committed encoder's slots, per number of pucks; then each variant in
    ``influence_detection_slots/`` (options that differ from the main run)."""
    data = _load(name)
    if data is None:
        return []
    lines = _slots_table(data, name, "**CAI from pixels** (MultiObjectRearrange push with control "
                         f"labels; the encoder `{data.get('encoder', '-')}`; ")  # fmt: skip
    base = data.get("config", {})
    for path in sorted((RESULTS / "influence_detection_slots").glob("*.json")):
        variant = _load(path.relative_to(RESULTS).as_posix())
        config = variant.get("config", {})
        changed = ", ".join(
            f"`{k}` {config[k]}" for k in sorted(config) if config[k] != base.get(k)
        )
        lines += _slots_table(
            variant,
            path.relative_to(RESULTS).as_posix(),
            f"**CAI from pixels, variant `{path.stem}`** (options that differ from the run "
            f"above: {changed or 'none'}; ",
        )
    return lines


def _slots_table(data: dict, name: str, title: str) -> list[str]:
    def auc_ap(m: dict | None) -> str:
        if not m or m.get("auc") is None:
            return (m or {}).get("note", "-")
        return f"{m['auc']:.3f} / {m['ap']:.3f}"

    rows = []
    for n, r in data["results"].items():
        timing = r.get("timing_per_frame_1_thread") or {}
        rows.append(
            f"| {n} | {auc_ap(r.get('state'))} | {auc_ap(r.get('slots'))} | "
            f"{auc_ap(r.get('slots_where_puck_seen'))} | "
            f"{auc_ap(r.get('slots_where_puck_held'))} | "
            f"{_fmt((r.get('coverage') or {}).get('puck_entity_seen'))} | "
            f"{_fmt(timing.get('total_ms'), '.1f')} |"
        )
    return [
        f"{title}`benchmarks/results/{name}`), {_run(data)}:",
        "",
        "| pucks | AUC / AP, true state | AUC / AP, slots | AUC / AP, slots where the puck is "
        "seen | AUC / AP, slots where it is hidden | share of steps the puck is seen | "
        "encode + score (ms / frame) |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def scoring_speed(name: str = "cai_scoring_speed.json") -> list[str]:
    data = _load(name)
    if data is None:
        return _missing(name)
    best, err = data["best"], data["bf16_vs_fp32"]
    memory = {row["dtype"]: row["peak_increase_mib"] for row in data["memory_100k_states"]}
    return [
        f"**CAI scoring speed** (K={data['setup']['num_samples_K']}, {data['setup']['model']}), "
        f"{_run(data)}: "
        f"fp32 {best['fp32']['best_states_per_s']:,.0f} states/s, "
        f"bf16 {best['bf16']['best_states_per_s']:,.0f} states/s "
        f"(goal {data['goal_states_per_s']:,}); bf16 vs fp32 score error max "
        f"{err['max_abs_error']:.4f}, mean {err['mean_abs_error']:.5f} nats; peak memory for 100k "
        f"states +{memory.get('fp32', float('nan')):.0f} MiB (fp32), "
        f"+{memory.get('bf16', float('nan')):.0f} MiB (bf16)." + _earlier_scoring(data),
        "",
    ]


def _earlier_scoring(data: dict) -> str:
    """The earlier runs that ``cai_scoring_speed.json`` keeps (``previous_runs``)."""
    parts = []
    for run in data.get("previous_runs", []):
        best = run.get("best") or {}
        speeds = ", ".join(
            f"{dtype} {best[dtype]['best_states_per_s']:,.0f}" for dtype in best if best[dtype]
        )
        host = host_summary(run["host"]) if run.get("host") else "host not recorded"
        load = run.get("load_avg_1min_start")
        when = f"{run.get('started') or 'undated'}"
        when += f", load {load:.1f}" if isinstance(load, (int, float)) else ""
        parts.append(f"{speeds} states/s ({when}; {host})")
    return f" Earlier runs: {'; '.join(parts)}." if parts else ""


def collector_scaling(name: str = "collector_scaling.json") -> list[str]:
    """Collection under ``local`` / ``multi`` / ``ray`` (``benchmarks/collector_scaling.py``), and
    what more workers would change for whole runs, from the measured phase costs."""
    data = _load(name)
    if data is None:
        return []
    rows = []
    for policy, results in data["results"].items():
        for r in results:
            update = r.get("weight_update_s")
            rows.append(
                f"| {policy} | {r['kind']} | {r['workers']} | {r['startup_s']:.1f} | "
                f"{r['batch_s_median']:.2f} | {r['frames_per_s']:.0f} | "
                + ("-" if update is None else f"{1000 * update:.0f}")
                + " |"
            )
    lines = [
        f"**Collectors** ({data['settings'].get('fetch_env', '')} CAI-all exploration policy and "
        f"the SMORL ground-truth policy, {data['settings'].get('batches')} batches each; "
        f"{data.get('contended', '')}), {_run(data)}:",
        "",
        "| policy | collector | workers | startup (s) | batch (s, median) | frames/s | weight "
        "update (ms) |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Ray: starting the local cluster took {data['ray_init_s']:.1f} s, and each batch costs "
        f"{data['ray_per_batch_overhead_s']:.3f} s more than in a local worker.",
        "",
    ]
    projection = data.get("cluster_projection") or {}
    if projection.get("rows"):
        counts = sorted(projection["rows"][0]["s_per_episode_with_n_workers"], key=int)
        lines += [
            f"What N collection workers would change for a training run: seconds per training "
            f"episode ({projection.get('method', '')}):",
            "",
            "| measured run | variant | serial share | "
            + " | ".join(f"N = {n}" for n in counts)
            + " | max speedup |",
            "|---|---|---|" + "---|" * len(counts) + "---|",
        ]
        for r in projection["rows"]:
            options = " ".join(r.get("options", [])) or "release config"
            lines.append(
                f"| `{Path(r['file']).name}` ({options}) | {r['variant']} | "
                f"{r['serial_share']:.2f} | "
                + " | ".join(f"{r['s_per_episode_with_n_workers'][n]:.2f}" for n in counts)
                + f" | {r['max_speedup']:.2f}x |"
            )
        lines.append("")
    if data.get("sweep_projection"):
        lines += [f"Seed sweeps: {data['sweep_projection']}.", ""]
    return lines


def env_throughput() -> list[str]:
    data = _load("env_throughput.json")
    if data is None:
        return _missing("env_throughput.json")
    lines = [
        f"**Env throughput** (one process, random actions), {_run(data)}:",
        "",
        "| env | obs | TorchRL steps/s | raw gymnasium steps/s | ratio |",
        "|---|---|---|---|---|",
    ]
    for row in data["results"]:
        obs = f"pixels {data['image_size']}px" if row["pixels"] else "state"
        if "batch_size" in row:
            obs += f", batch {row['batch_size']}"
        gym = f"{row['gym_steps_per_s']:,.0f}" if "gym_steps_per_s" in row else "-"
        ratio = f"{row['ratio']:.2f}" if "ratio" in row else "-"
        lines.append(
            f"| {row['env']} | {obs} | {row['torchrl_steps_per_s']:,.0f} | {gym} | {ratio} |"
        )
    return [*lines, ""]


def _fmt(value, spec: str = ".2f", none: str = "-") -> str:
    return none if value is None else format(value, spec)


def _run_folder(run: dict) -> str:
    """The run's folder name (its ``--logdir`` without the ``seed<k>``), else its variant."""
    found = re.search(r"--logdir\s+(\S+)", run.get("command") or "")
    return Path(found.group(1)).parent.name if found else run["variant"]


def cai_rl() -> list[str]:
    data = _load("cai_rl/summary.json")
    if data is None:
        return _missing("cai_rl/summary.json")
    lines = [
        "**CAI in RL** (`examples/cai_ddpg_her.py`, one seed per row; success of deterministic test "
        "episodes; curves in `benchmarks/results/cai_rl/`), "
        + ", ".join(f"`{c}`" for c in data.get("commands", [data.get("command")]))
        + ":",
        "",
        "| env | run (preset) | seed | CAI model | targets | episodes | last success | best "
        "| to 0.6 | to 0.9 | moved / lifted (last) | s / episode | host |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run in data["runs"]:
        mult = run.get("cai_multiplier", -1)
        cai = "-"
        if run["variant"] not in ("her", "per"):
            precision = "bf16" if run.get("cai_bf16", True) else "fp32"
            if precision == "fp32" and run.get("cai_score_bf16", False):
                precision = "fp32 (bf16 scoring)"
            steps = "paper" if mult < 0 else f"{mult:g}"
            initial = run.get("cai_multiplier_initial", 8.0)
            if mult >= 0:  # the first call's multiplier (the reference's: x8)
                steps += f" (first x{initial:g})"
            cai = f"x{steps} {precision} {run.get('cai_variance_head', 'shared')}"
        targets = "per update" if run.get("target_update") == "update" else "per episode"
        episodes = f"{run['episodes']}" + (
            f" of {run['target_episodes']} (partial)" if run["partial"] else ""
        )
        lines.append(
            f"| {run['env']} | {_run_folder(run)} | {run.get('seed', 0)} | {cai} | {targets} | "
            f"{episodes} | "
            f"{_fmt(run['last_success_rate'])} | {_fmt(run['best_success_rate'])} | "
            f"{_fmt(run['episodes_to_0.6'], '.0f')} | {_fmt(run['episodes_to_0.9'], '.0f')} | "
            f"{_fmt(run['last_object_moved'])} / {_fmt(run['last_object_lifted'])} | "
            f"{_fmt(run['s_per_episode'])} | {_run_host(run)} |"
        )
    lines += [
        "",
        "_CAI model_: model updates per new transition after the first training call (REFERENCE "
        "gives 4 for `all` / `act` and 2 otherwise; the authors' released CAI-all config uses 2), "
        "and at the first call (the reference's: x8), "
        "the training precision, and the variance head (`shared`, or the release's spectral-norm "
        "head, `spectral`). _targets_: soft target updates after every DDPG update (the "
        "release) or once per episode. "
        "_moved / lifted_: share of test episodes in which the object moved > 5 cm / rose > 5 cm. "
        "_s / episode_ is the run's wall-clock over its episodes (collection, updates, CAI model "
        "training and rescoring, evaluation), measured while two or three runs shared the 2 "
        "cores. _run_: the run's folder under `benchmarks/results/cai_rl/<env>/`, the name of "
        "the preset that reproduces it. " + _machines_note(),
        "",
    ]
    return lines


def cai_rl_eval(name: str = "cai_rl/FetchPickAndPlace/eval_200.json") -> list[str]:
    data = _load(name)
    if data is None:
        return _missing(name)
    rows = [
        f"{r['variant']} seed {r['seed']} {r['success_rate']:.3f} "
        f"[{r['success_95ci'][0]:.2f}, {r['success_95ci'][1]:.2f}] (in the run "
        f"{r['in_run_success_rate']:.2f}; moved {r['object_moved']:.2f}, lifted "
        f"{r['object_lifted']:.2f})"
        for r in data["runs"]
    ]
    return [
        f"**More test episodes for the final checkpoints** ({data['episodes']} deterministic "
        f"episodes each, the same seeded envs for every run, success with its 95 % Wilson "
        f"interval; `benchmarks/results/{name}`), {_run(data)}: " + "; ".join(rows) + ".",
        "",
    ]


def cai_episode_cost(name: str = "cai_rl_episode_cost.json") -> list[str]:
    data = _load(name)
    if data is None:
        return _missing(name)
    lines = []
    summary = data.get("summary_projected_s_per_episode")
    if summary:
        cur = summary["current"]
        her, cai = cur["her"], cur["all"]
        top = sorted(cai["phases"].items(), key=lambda kv: -kv[1])[:4]
        phases = ", ".join(f"{k} {v:.2f} s" for k, v in top)
        extra = " ".join(data.get("extra_options", []))
        extra = f"`{extra}`" if extra else "none"
        rounds = summary["rounds"]
        lines += [
            f"**CAI-all episode cost** (`examples/cai_ddpg_her.py` release config, options beyond "
            f"it: {extra}; {data['torch_threads']} thread; the slice's phases projected to "
            f"{data['rounds'][-1]['runs']['current']['all']['projected_episodes']:,} episodes, "
            f"{'mean of ' if rounds > 1 else ''}{rounds} round{'s' if rounds > 1 else ''}, "
            f"HER and CAI-all in the same run), {_run(data)}: HER {her['total']:.2f} s "
            f"per episode, CAI-all {cai['total']:.2f} s = {cur['all_over_her']:.2f}x (goal <= "
            f"2x); CAI-all's largest phases: {phases}.",
            "",
        ]
    curve = data.get("model_curve")
    if curve:
        has_detection = any("detection" in row for row in curve["curve"])
        head = "| model steps | train NLL | held-out NLL |"
        rule = "|---|---|---|"
        if has_detection:
            head += " CAI AUC / AP (all labelled) | CAI AUC / AP (random episodes) |"
            rule += "---|---|"
        lines += [
            f"**CAI model against its gradient steps** (a fresh model of the example trained on "
            f"the first {curve['train_transitions']:,} transitions of a CAI-all run, as at the "
            f"schedule's first call, which takes {curve['schedule_first_call_steps']:,} steps; "
            f"held out: the next {curve['held_out_transitions']:,})"
            + (
                f"; detection on {curve['detection_episodes']['random']} random and "
                f"{curve['detection_episodes']['scripted']} scripted labelled FetchPickAndPlace "
                "episodes"
                if has_detection
                else ""
            )
            + f", {_run(dict(curve, date=data.get('date'), machine=data.get('machine')))}:",
            "",
            head,
            rule,
        ]
        for row in curve["curve"]:
            line = f"| {row['steps']:,} | {row['train_nll']:.2f} | {row['held_out_nll']:.2f} |"
            if has_detection:
                d = row["detection"]
                line += (
                    f" {d['all']['auc']:.3f} / {d['all']['ap']:.3f} |"
                    f" {d['random']['auc']:.3f} / {d['random']['ap']:.3f} |"
                )
            lines.append(line)
        lines.append("")
    return lines


def cai_episode_cost_sigmoid_tanh() -> list[str]:
    """The release-options cost with SigmoidTanh and the diagnostics timed apart, and its
    baseline revision (``--baseline-ref``) measured in the same run."""
    name = "cai_rl_episode_cost_sigmoid_tanh.json"
    data = _load(name)
    if data is None:
        return _missing(name)
    lines = cai_episode_cost(name)
    base = data["summary_projected_s_per_episode"].get("baseline")
    if base:
        revs = [r["revisions"]["baseline"] for r in data["rounds"] if "baseline" in r["revisions"]]
        lines[-2] += (
            f" The baseline revision {revs[0][:7] if revs else '?'} (torch.tanh, the first round "
            f"only): HER "
            f"{base['her']['total']:.2f} s, CAI-all {base['all']['total']:.2f} s = "
            f"{base['all_over_her']:.2f}x."
        )
    return lines


def cai_episode_cost_cheap() -> list[str]:
    """The same projection for the cheaper model schedule (8x fewer model updates)."""
    return cai_episode_cost("cai_rl_episode_cost_cheap.json")


def cai_episode_cost_m05() -> list[str]:
    """The same projection for x0.5 model updates after a x1 first call (4x fewer)."""
    return cai_episode_cost("cai_rl_episode_cost_m05.json")


def cai_episode_cost_first8() -> list[str]:
    """The same projection for x0.25 model updates after the reference's x8 first call."""
    return cai_episode_cost("cai_rl_episode_cost_first8.json")


def cai_episode_cost_score_bf16() -> list[str]:
    """The x8-first projection again on one host, with fp32 and then bf16 scoring."""
    names = ("cai_rl_episode_cost_first8_rerun.json", "cai_rl_episode_cost_first8_score_bf16.json")
    found = [_load(name) for name in names]
    if any(data is None for data in found):
        return []
    lines = []
    for name in names:
        lines += cai_episode_cost(name)
    (fp32, bf16) = (data["summary_projected_s_per_episode"]["current"] for data in found)
    where = f" on one machine ({found[0]['date'][:10]})" if found[0].get("date") else ""
    lines += [
        f"The two runs above ran one after the other{where}: bf16 scoring "
        f"(`--cai-score-bf16`, the model still trained in fp32) takes CAI-all's projected "
        f"rescoring from {fp32['all']['phases']['rescore']:.2f} to "
        f"{bf16['all']['phases']['rescore']:.2f} s per episode and its episode from "
        f"{fp32['all']['total']:.2f} to {bf16['all']['total']:.2f} s (HER "
        f"{fp32['her']['total']:.2f} and {bf16['her']['total']:.2f} s: "
        f"{fp32['all_over_her']:.2f}x and {bf16['all_over_her']:.2f}x). The option does not "
        f"touch CAI-all's DDPG updates, which took {fp32['all']['phases']['ddpg_update']:.2f} and "
        f"{bf16['all']['phases']['ddpg_update']:.2f} s: the load of the other job beside them "
        "moved that much between the runs, so only the rescoring phase compares.",
        "",
    ]
    return lines


def sampler_speed() -> list[str]:
    data = _load("cai_sampler_speed.json")
    if data is None:
        return _missing("cai_sampler_speed.json")
    r, setup = data["results"], data["setup"]

    def ms(key: str) -> str:
        return f"{r[key]['median_ms']:.2f} ms"

    return [
        f"**CAI-prioritized sampling** ({setup['episodes']:,} episodes x "
        f"{setup['steps_per_episode']} steps, batch {setup['batch_size']}, 1 thread), "
        f"{_run(data)}: sample {ms('cai_sample')} (uniform sampler {ms('random_sample')}); "
        f"after a 50-step priority update (re-rank) {ms('cai_sample_after_update')}.",
        "",
    ]


def tanh_speed() -> list[str]:
    """``benchmarks/tanh_speed.py``: torch.tanh against SigmoidTanh in the CAI model."""
    data = _load("tanh_speed.json")
    if data is None:
        return _missing("tanh_speed.json")
    med, up, diff = data["median"], data["speedup_SigmoidTanh"], data["difference"]

    def pair(key: str, spec: str, unit: str) -> str:
        a, b = med[key]["torch.tanh"], med[key]["SigmoidTanh"]
        return f"{a:{spec}} {unit} (torch.tanh) / {b:{spec}} {unit} (SigmoidTanh), {up[key]:.2f}x"

    return [
        f"**tanh in the CAI model** (`SigmoidTanh`: `2 sigmoid(2x) - 1`; medians of "
        f"{len(data['rounds'])} interleaved rounds), {_run(data)}: model step (batch 500) "
        f"{pair('model_step_ms', '.1f', 'ms')}; scoring (32 actions per state) "
        f"{pair('scoring_states_per_s', ',.0f', 'states/s')}; the activation alone at "
        f"[500, 256] {pair('forward_500x256_ms', '.2f', 'ms')}, in place at [4096, 256] "
        f"{pair('in_place_4096x256_ms', '.2f', 'ms')}. Largest difference: "
        f"{diff['activation_max_abs_float32']:.1e} in the activation (float32), "
        f"{diff['scores_max_abs_after_200_steps']:.1e} in the scores after 200 identical "
        "training steps.",
        "",
    ]


def compute_bound() -> list[str]:
    """``benchmarks/cai_compute_bound.py``: the CAI model step and scoring against mm's rate."""
    data = _load("cai_compute_bound.json")
    if data is None:
        return _missing("cai_compute_bound.json")
    train, score, peak = data["train"], data["score"], data["peak_gflop_per_s"]

    def shares(phase: dict) -> str:
        return ", ".join(f"{k} {v:.0%}" for k, v in phase["profiled_self_time_share"].items())

    return [
        f"**Where the CAI model's time goes** ({data['model']}; FLOPs counted by "
        f"`FlopCounterMode`, rates over the plain wall time), {_run(data)}: a training step "
        f"(batch {data['batch_size']}) takes {train['ms_per_step']:.1f} ms for "
        f"{train['gflop_per_step']:.2f} GFLOP, {train['gflop_per_s']:.1f} GFLOP/s, "
        f"{train['of_peak']:.0%} of plain `torch.mm` at [500, 256] x [256, 256] "
        f"({peak['train_500x256x256']:.0f} GFLOP/s); op self time: {shares(train)}. Scoring "
        f"({data['num_samples']} actions per state) runs {score['states_per_s']:,.0f} states/s at "
        f"{score['mflop_per_state']:.1f} MFLOP per state, {score['gflop_per_s']:.1f} GFLOP/s, "
        f"{score['of_peak']:.0%} of `torch.mm` on a scoring chunk "
        f"({peak['score_chunk_x256x256']:.0f} GFLOP/s); op self time: {shares(score)}.",
        "",
    ]


def model_update(name: str = "cai_model_update.json", note: str = "") -> list[str]:
    data = _load(name)
    if data is None:
        return _missing(name)
    rows = []
    for name, res in data["results"].items():
        det = res["detection"]
        rows.append(
            f"| {name} | {res['ms_per_update']:.2f} | {res['test_nll']:.3f} | "
            f"{det['scored_fp32']['auc']:.3f} / {det['scored_fp32']['ap']:.3f} | "
            f"{det['scored_bf16']['auc']:.3f} / {det['scored_bf16']['ap']:.3f} |"
        )
    setup = data["setup"]
    return [
        f"**CAI model update** ({setup['model']}, batch {setup['batch_size']}, "
        f"{setup['steps']} steps on {setup['train_transitions']:,} FetchPickAndPlace "
        f"transitions, {data['threads']} thread, load {data['load_before'][0]:.1f} at the start), "
        f"{_run(data)}:{note}",
        "",
        "| training | ms / update | held-out NLL | AUC / AP (fp32 scoring) | AUC / AP (bf16 scoring) |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ]


def model_update_other_hosts() -> list[str]:
    """The same benchmark rerun on other hosts (``cai_model_update_<host>.json``, committed)."""
    lines = []
    for path in _tracked(RESULTS.glob("cai_model_update_*.json")):
        if path.stem in ("cai_model_update_200ep",):
            continue
        lines += model_update(path.name)
    return lines


def scoring_speed_other_hosts() -> list[str]:
    """``cai_scoring_speed_<host>.json``: the scoring benchmark rerun on other hosts."""
    lines = []
    for path in _tracked(RESULTS.glob("cai_scoring_speed_*.json")):
        lines += scoring_speed(path.name)
    return lines


def variance_head() -> list[str]:
    return model_update(
        "cai_variance_head.json",
        " `spectral` is the authors' released variance head (separate spectral-norm variance "
        "layer), the default of `examples/cai_ddpg_her.py` since this comparison; the timings "
        "were taken while three other jobs shared the 2 cores, so only the quality columns "
        "compare.",
    )


def _robot_look(held: dict) -> str:
    rgba = held.get("robot_rgba")
    if rgba is None:
        return ", Fetch's own robot colours"
    return f", robot drawn in one colour `robot_rgba={tuple(rgba)}`"


def feature_models(metrics) -> list[str]:
    """DINOSAUR and the video model on the in-domain MAE ViT (their own benchmark files)."""
    rows = []
    for name in ("dinosaur", "video"):
        data = _load(f"object_discovery_{name}.json")
        if data is not None:
            rows.append((name, data))
    if not rows:
        return []
    cfg = rows[0][1]["config"]
    lines = [
        f"**Feature reconstruction** on a ViT pre-trained MAE-style on the env's own frames "
        f"(patch {cfg.get('patch_size')}, width {cfg.get('vit_dim')}, depth "
        f"{cfg.get('vit_depth')}; frozen), on the same held-out episodes "
        "(`benchmarks/results/object_discovery_{dinosaur,video}.json`; `mask_max_mean` is the "
        "mean of the largest slot mask per pixel, 1 / K for masks that pick no slot):",
        "",
        "| model | steps | "
        + " | ".join(label for _, label, _ in metrics[:3] + metrics[4:6])
        + " | mask_max_mean | latency (ms) |",
        "|---|---|" + "---|" * 7,
    ]
    pixel = (_load("object_discovery.json") or {}).get("results", {})
    pixel_ari = pixel.get("pixel_model", {}).get("fg_ari")
    verdicts = []
    for _, data in rows:
        res = data["results"]
        r = res[data["results_key"]]
        values = " | ".join(_fmt(r.get(k), spec) for k, _, spec in metrics[:3] + metrics[4:6])
        lines.append(
            f"| {data['model']} (`{data['checkpoint']}`) | {data['steps']} | {values} | "
            f"{_fmt(r.get('mask_max_mean'), '.3f')} | {_fmt(r.get('latency_ms'), '.1f')} |"
        )
        block = res["block_pattern"]["fg_ari"]
        side = "below" if r["fg_ari"] < block else "above"
        verdicts.append(f"{data['model']} {side} the block pattern ({block:.3f})")
    best = max(data["results"][data["results_key"]]["fg_ari"] for _, data in rows)
    beats = pixel_ari is not None and best > pixel_ari
    lines += [
        "",
        f"Feature reconstruction {'beats' if beats else 'does not beat'} the pixel model here "
        f"(image FG-ARI {best:.3f} at best vs {_fmt(pixel_ari, '.3f')}): "
        + "; ".join(verdicts)
        + ".",
        "",
    ]
    return lines


def object_discovery() -> list[str]:
    data = _load("object_discovery.json")
    if data is None:
        return _missing("object_discovery.json")
    res, cfg, held = data["results"], data["config"], data["held_out"]
    columns = [k for k in ("block_pattern", "pixel_model", "pixel_model_recurrent") if k in res]
    metrics = (
        ("fg_ari", "image FG-ARI", ".3f"),
        ("mbo", "image mBO", ".3f"),
        ("video_fg_ari", "video FG-ARI", ".3f"),
        ("video_mbo", "video mBO", ".3f"),
        ("where_error_px", "`where` error (px)", ".1f"),
        ("what_reid_present", "`what` re-identification (present slots)", ".3f"),
        ("what_reid", "`what` re-identification (all slots)", ".3f"),
        ("what_reid_moved", "`what` re-id, pucks moved > 3 px", ".3f"),
        ("what_reid_present_soft_masks", '`what` re-id (present), `what_masks="soft"`', ".3f"),
    )
    targets = data.get("targets", {})
    lines = [
        f"**Object discovery** (`SlotSegmenter`: Slot Attention masks painted with each slot's mean "
        f"colour, {cfg['num_slots']} slots, {data['steps']} steps on 1 CPU thread, checkpoint "
        f"`{data['checkpoint']}`; held-out MultiObjectRearrange episodes with "
        f"{', '.join(map(str, held['n_objects']))} pucks, {held['episodes_per_count']} x "
        f"{held['episode_steps']} frames each, {held['image_size']}x{held['image_size']}, camera "
        f"zoom {held['camera_zoom']}{_robot_look(held)}), `python benchmarks/object_discovery.py`; "
        "commands in `benchmarks/results/slots/command.txt`:",
        "",
        "| metric | " + " | ".join(c.replace("_", " ") for c in columns) + " | target |",
        "|---|" + "---|" * len(columns) + "---|",
    ]
    for key, label, spec in metrics:
        t = targets.get(key)
        target = "-" if t is None else f"{t['target']} ({'met' if t['met'] else 'missed'})"
        values = " | ".join(_fmt(res[c].get(key), spec) for c in columns)
        lines.append(f"| {label} | {values} | {target} |")
    pixel = res.get("pixel_model", {})
    latency = targets.get("latency_ms")
    lines += [
        "",
        f"Encoding latency {_fmt(pixel.get('latency_ms'), '.1f')} ms per 64x64 frame "
        f"(`SlotEncoderTransform`, batch 1; target {latency['target'] if latency else '-'}); "
        f"training {_fmt(pixel.get('train_images_per_s_run'), '.1f')} images/s in the "
        f"training run and {_fmt(pixel.get('train_images_per_s_measured'), '.1f')} images/s "
        "timed by the benchmark"
        + _latency_history(data)
        + ". _pixel model recurrent_ carries the slots from frame to frame (the model was not "
        "trained that way). Targets met: "
        f"{sum(t['met'] for t in targets.values())} of {len(targets)}.",
        "",
    ]
    seeds = pixel.get("init_seeds") or {}
    if len(seeds) > 1:
        ranges = []
        for key, label, spec in metrics:
            vals = [v[key] for v in seeds.values() if key in v]
            if vals:
                ranges.append(f"{label} {_fmt(min(vals), spec)}-{_fmt(max(vals), spec)}")
        lines += [
            f"The pixel model's initial slots are a Gaussian draw; over draws (seeds "
            f"{', '.join(seeds)}; the table and the transform use seed 0): "
            + ", ".join(ranges)
            + ".",
            "",
        ]
    elif seeds:
        lines += ["The pixel model's initial slots are learned queries: no draw to vary.", ""]
    compiled = pixel.get("latency_ms_compiled")
    if compiled is not None:
        lines += [
            f"Under `torch.compile` (`SlotEncoderTransform(compile=True)`) the same frame takes "
            f"{_fmt(compiled, '.1f')} ms, against {_fmt(pixel.get('latency_ms_eager_after'), '.1f')}"
            f" ms eager timed right after it (compiling took {_fmt(pixel.get('compile_s'), '.0f')}"
            f" s; 1-min load average {_fmt(pixel.get('latency_load_average'), '.1f')} on the 2 "
            "shared cores).",
            "",
        ]
    lines += feature_models(metrics)
    other = _load("object_discovery_fetch_look.json")
    if other is not None:
        o, oc = other["results"]["pixel_model"], other["config"]
        lines += [
            f"On Fetch's own robot colours, the earlier encoder (`{other['checkpoint']}`, "
            f"{oc['num_slots']} slots initialised {oc.get('slot_init', 'gaussian')}, "
            f"{other['steps']} steps; `benchmarks/results/object_discovery_fetch_look.json`) "
            f"reaches image FG-ARI {_fmt(o['fg_ari'], '.3f')}, mBO {_fmt(o['mbo'], '.3f')}, "
            f"video FG-ARI {_fmt(o['video_fg_ari'], '.3f')}, `where` error "
            f"{_fmt(o['where_error_px'], '.1f')} px, `what` re-identification (present slots) "
            f"{_fmt(o.get('what_reid_present'), '.3f')}: the multi-coloured arm takes several "
            "slots.",
            "",
        ]
    return lines


def object_discovery_textured(name: str = "object_discovery_textured.json") -> list[str]:
    """The textured scene (``benchmarks/object_discovery_textured.py``): every model's masks."""
    data = _load(name)
    if data is None:
        return []
    metrics = (("fg_ari", "image FG-ARI"), ("mbo", "image mBO"), ("video_fg_ari", "video FG-ARI"))
    lines = [
        f"**Object discovery on the textured scene** (held-out episodes with "
        f"{', '.join(map(str, data.get('env', {}).get('n_objects', [])))} pucks; "
        f"`benchmarks/results/{name}`), {_run(data)}:",
        "",
        "| model | " + " | ".join(label for _, label in metrics) + " | note |",
        "|---|" + "---|" * (len(metrics) + 1),
    ]
    for model, r in data["results"].items():
        values = " | ".join(_fmt(r.get(k), ".3f") for k, _ in metrics)
        note = r.get("reason") or (f"{r['steps']} steps" if r.get("steps") else "")
        lines.append(f"| {model.replace('_', ' ')} | {values} | {note} |")
    targets = data.get("targets") or {}
    if targets:
        lines += ["", "Targets: " + "; ".join(f"`{k}` {v}" for k, v in targets.items()) + "."]
    return [*lines, ""]


def slot_presence(name: str = "slot_presence.json") -> list[str]:
    """Which slots of the committed encoder count as present, under each presence rule."""
    data = _load(name)
    if data is None:
        return _missing(name)
    kinds = ("puck", "robot", "background", "nothing")

    def count(c: dict) -> str:
        return f"{c['present']:.2f} ({' / '.join(f'{c[k]:.2f}' for k in kinds)})"

    rows = [
        f"| {rule} | {', '.join(f'`{k}={v}`' for k, v in r['options'].items()) or 'defaults'} | "
        f"{count(r['frames'])} | {count(r['goal_images'])} | "
        f"{r['frames']['pucks_with_a_present_slot']:.2f} | "
        f"{r['training_goals_that_are_pucks']:.2f} |"
        for rule, r in data["rules"].items()
    ]
    spread = next(iter(data["rules"].values())).get("ranges", {})
    spreads = "; ".join(
        f"{kind} {s['spread']['min']:.2f}-{s['spread']['max']:.2f}"
        for kind, s in spread.items()
        if "spread" in s
    )
    return [
        f"**Slot presence** (the committed encoder `{data['encoder']}` on {data['episodes']} "
        f"MultiObjectRearrange episodes of {data['steps']} steps, {data['n_objects']} pucks; "
        f"`SlotEncoderTransform`'s `present` under each SMORL presence rule, "
        f"`make_smorl_env(slot_presence=...)`), {_run(data)}:",
        "",
        "| rule | options | present slots per frame (puck / robot / background / nothing) "
        "| per goal image | pucks with a present slot | training goals that are pucks |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
        f"Spread of each kind of slot's mask (`sqrt(sx * sy)` of `where`; a uniform mask has "
        f"{1 / math.sqrt(3):.3f}): {spreads}.",
        "",
    ]


def smorl() -> list[str]:
    data = _load("smorl/summary.json")
    if data is None:
        return _missing("smorl/summary.json")
    lines = [
        "**SMORL** (`examples/smorl.py`, SAC on MultiObjectRearrange, one seed each; ground-truth "
        "slots (`gt_`) or the committed slot encoder (`slots_`); "
        "average final object distance over evaluation episodes by sub-goal composition, against "
        "the passive policy on the same episodes; runs in `benchmarks/results/smorl/`), "
        f"`{data['command']}`; _run_ is the run's folder, the name of the preset that "
        "reproduces it:",
        "",
        "| run (preset) | action scale (m) | env steps | updates (batch, per env step) "
        "| final distance / passive (last) | per evaluation | success | env steps/s | updates/s "
        "| host |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run in data["runs"]:
        steps = f"{run['env_steps']:,}" + (
            f" of {run['target_env_steps']:,} (partial)" if run["partial"] else ""
        )
        per_eval = ", ".join(f"{r:.2f}" for _, r in run["ratio_to_passive_per_eval"])
        lines.append(
            f"| {run['name']} | {run.get('action_scale', 0.05):g} | {steps} | "
            f"{run['updates']:,} ({run['batch_size']}, "
            f"{run['utd']:g}) | {_fmt(run['last_avg_final_distance'], '.3f')} / "
            f"{_fmt(run['last_passive_distance'], '.3f')} = "
            f"{_fmt(run['last_ratio_to_passive'])} | {per_eval} | "
            f"{_fmt(run['last_success_rate'])} | {run['env_steps_per_s']:.1f} | "
            f"{run['updates_per_s']:.1f}{' (compiled)' if run.get('compiled') else ''}"
            f" | {_run_host(run)} |"
        )
    runs = data["runs"]
    gt3 = _longest_run(runs, policy="attention", n_objects=3, eval_n_objects=3)
    flat3 = _longest_run(runs, policy="flat", n_objects=3)
    verdict = (
        "no 3-object SMORL run yet"
        if gt3 is None
        else f"{'met' if gt3['last_ratio_to_passive'] <= 0.5 else 'not met'} "
        f"({gt3['name']}: {gt3['last_ratio_to_passive']:.2f}; flat SAC "
        f"{_fmt(None if flat3 is None else flat3['last_ratio_to_passive'])})"
    )
    for workspace, rim_clamp in (
        ("reachable", False),
        ("inset", False),
        ("table", True),
        ("reachable", True),
        ("inset", True),
    ):
        other = _longest_run(
            runs,
            policy="attention",
            n_objects=3,
            eval_n_objects=3,
            workspace=workspace,
            rim_clamp=rim_clamp,
        )
        if other is None:
            continue
        state = _partial_steps(other)
        where = "the default workspace" if workspace == "table" else f"the {workspace} workspace"
        option = "" if workspace == "table" else f"`--workspace {workspace}`"
        if rim_clamp:
            where += " with the rim fix"
            option += ", `--rim-clamp`" if option else "`--rim-clamp`"
        best = min(x for _, x in other["ratio_to_passive_per_eval"])
        flat = _longest_run(
            runs, policy="flat", n_objects=3, workspace=workspace, rim_clamp=rim_clamp
        )
        flat_state = (
            ""
            if flat is None
            else f"; flat SAC {flat['last_ratio_to_passive']:.2f}{_partial_steps(flat)}"
        )
        verdict += (
            f"; in {where} ({option}) "
            f"{'met' if other['last_ratio_to_passive'] <= 0.5 else 'not met'} "
            f"({other['name']}: {other['last_ratio_to_passive']:.2f}, best {best:.2f}{state}"
            f"{flat_state})"
        )
    lines += [
        "",
        f"Target: GT SMORL on 3 objects at <= 0.50 of passive while flat SAC stays near 1: "
        f"{verdict}; the paper trains 3-4 x 10^5 env steps.",
        "",
    ]
    lines += [_machines_note(), ""]
    visual = _longest_run(
        runs,
        representation="slots",
        policy="attention",
        n_objects=2,
        rim_clamp=True,
        slot_permanence=20,
        scalor_network=True,
    ) or _longest_run(runs, representation="slots", policy="attention", n_objects=2)
    if visual is not None:
        state = (
            f"{visual['env_steps']:,} of {visual['target_env_steps']:,} env steps, partial"
            if visual["partial"]
            else f"{visual['env_steps']:,} env steps"
        )
        ood = _load(f"smorl/{visual['name']}/seed{visual['seed']}/ood.json") or {}
        larger = ood.get("results", {}).get("2")
        lines += [
            f"Target: visual SMORL on 2 objects clearly below passive: {visual['name']} "
            f"(the committed slot encoder; {state}) ends at "
            f"{visual['last_ratio_to_passive']:.2f} of passive, best "
            f"{min(r for _, r in visual['ratio_to_passive_per_eval']):.2f}"
            + (
                ""
                if larger is None
                else f"; evaluation episodes of its checkpoint at {ood['checkpoint_env_steps']:,} "
                f"env steps, ratio ± standard error (success, episodes): "
                f"{_ratio_with_error(larger)}"
            )
            + "."
            + _other_visual_runs(runs, visual),
            "",
        ]
    two = _longest_run(runs, policy="attention", n_objects=2, eval_n_objects=2)
    one = _longest_run(runs, policy="attention", n_objects=1, eval_n_objects=1)
    lines += _visual_one_object(runs, one)
    ood = None if two is None else _load(f"smorl/{two['name']}/seed{two['seed']}/ood.json")
    if ood is not None and "1" in ood["results"]:
        on_one = ood["results"]["1"]
        lines += [
            f"Out of distribution: the 2-object policy (`{two['name']}`, checkpoint at "
            f"{ood['checkpoint_env_steps']:,} env steps) on "
            + ", ".join(
                f"{n} object{'s' if n != '1' else ''}: {r['ratio_to_passive']:.2f} of passive "
                f"(success {r['success_rate']:.2f}, {r['eval_episodes']} episodes)"
                for n, r in sorted(ood["results"].items())
            )
            + (
                ""
                if one is None
                else f"; the policy trained on 1 object (`{one['name']}`) ends at "
                f"{one['last_ratio_to_passive']:.2f}. Target (as well on 1 object as one "
                f"trained on 1): {'met' if on_one['ratio_to_passive'] <= one['last_ratio_to_passive'] + 0.1 else 'not met'}"
                " (within 0.1)."
            ),
            "",
        ]
    return lines


def _visual_one_object(runs: list[dict], gt_one: dict | None) -> list[str]:
    """Visual SMORL on 1 object beside the ground-truth 1-object run at the same env steps."""
    visual = _longest_run(runs, representation="slots", policy="attention", n_objects=1)
    if visual is None:
        return []
    state = f"{visual['env_steps']:,} env steps" + ", partial" * bool(visual["partial"])
    ratios = visual["ratio_to_passive_per_eval"]
    line = (
        f"Visual SMORL on 1 object: {visual['name']} (the committed slot encoder; {state}) ends "
        f"at {visual['last_ratio_to_passive']:.2f} of passive, best {min(r for _, r in ratios):.2f}"
        f" (per evaluation: {', '.join(f'{r:.2f}' for _, r in ratios)})"
    )
    larger = _load(f"smorl/{visual['name']}/seed{visual['seed']}/ood.json")
    if larger is not None and "1" in larger["results"]:
        ev = larger["results"]["1"]
        line += (
            f"; {ev['eval_episodes']} evaluation episodes of the checkpoint at "
            f"{larger['checkpoint_env_steps']:,} env steps: {ev['ratio_to_passive']:.2f} of "
            f"passive (success {ev['success_rate']:.2f})"
        )
    if gt_one is not None:
        gt = dict(gt_one["ratio_to_passive_per_eval"])
        same = [f"{gt[steps]:.2f}" for steps, _ in ratios if steps in gt]
        if same:
            line += (
                f"; the ground-truth run {gt_one['name']} at the same env steps: {', '.join(same)}"
            )
    return [line + ".", ""]


def smorl_final_evals() -> list[str]:
    """The final checkpoints on more evaluation episodes (``ood.json`` on the trained number
    of objects), and with every attempt held for H steps (``ood_full_attempts.json``)."""
    data = _load("smorl/summary.json")
    if data is None:
        return []
    rows = []
    for run in data["runs"]:
        folder = f"smorl/{run['name']}/seed{run['seed']}"
        n = str(run["n_objects"])
        evals = [_load(f"{folder}/{name}") for name in ("ood.json", "ood_full_attempts.json")]
        cells = [None if ev is None or n not in ev["results"] else ev["results"][n] for ev in evals]
        if cells[0] is None and cells[1] is None:
            continue
        steps = next(ev["checkpoint_env_steps"] for ev in evals if ev is not None)
        shown = ["-" if c is None else _ratio_with_error(c) for c in cells]
        host = _host(next(ev for ev in evals if ev is not None))
        rows.append(f"| {run['name']} | {steps:,} | {shown[0]} | {shown[1]} | {host} |")
    if not rows:
        return []
    return [
        "**Final checkpoints on more episodes** (`python benchmarks/smorl_eval_ood.py RUN_DIR "
        "--eval-n-objects N --episodes K`, on the trained number of objects; "
        "`--full-attempts` holds every attempt for its H steps, as the authors' code does, "
        "instead of moving on once its sub-goal is solved; ± one standard error of the final "
        "distance over the episodes, divided by the passive distance, where recorded):",
        "",
        "| run | checkpoint (env steps) | final distance / passive (success, episodes) "
        "| the same, attempts held for H steps | host |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ]


def _partial_steps(run: dict) -> str:
    """``", 30,000 of 150,000 env steps"`` for a partial SMORL run, ``""`` for a finished one."""
    return f", {run['env_steps']:,} of {run['target_env_steps']:,} env steps" * bool(run["partial"])


def _ratio_with_error(ev: dict) -> str:
    """``ratio +- standard error (success, episodes)``; the error treats the passive distance
    (the same episodes' start) as fixed: ``final_distance_sem / passive_distance``."""
    error = ev.get("final_distance_sem")
    shown = f"{ev['ratio_to_passive']:.2f}"
    if error is not None and not math.isnan(error):
        shown += f" ± {error / ev['passive_distance']:.2f}"
    return f"{shown} ({ev['success_rate']:.2f}, {ev['eval_episodes']})"


def smorl_eval_traces() -> list[str]:
    data = _load("smorl/summary.json")
    if data is None:
        return []
    rows = []
    for run in data["runs"]:
        trace = _load(f"smorl/{run['name']}/seed{run['seed']}/eval_trace.json")
        if trace is None:
            continue
        first = trace["attempts_by_order"]["0"]
        later = [a for k, a in trace["attempts_by_order"].items() if k != "0"]
        n_later = sum(a["attempts"] for a in later)
        solved_later = sum(a["goal_solved"] * a["attempts"] for a in later) / max(n_later, 1)
        every = trace["attempts"]
        rows.append(
            f"| {run['name']} | {trace['checkpoint_env_steps']:,} | {trace['episodes']} | "
            f"{every['attempts']} | {first['goal_solved']:.2f} | {solved_later:.2f} | "
            f"{every['stalled']:.2f} | {every['arm_at_edge']:.2f} | {every['knocked_off']:.2f} | "
            f"{trace['pucks_solved_at_some_point']:.2f} / {trace['pucks_solved_at_end']:.2f} | "
            f"{trace['pucks_at_rim_at_end']:.2f} | {trace['ratio_to_passive']:.2f} | "
            f"{_host(trace)} |"
        )
    if not rows:
        return []
    return [
        "**Where the composition fails** (`python benchmarks/smorl_eval_trace.py RUN_DIR "
        "--episodes 20`: the final checkpoint on other evaluation episodes; per sub-goal "
        "attempt, shares of attempts):",
        "",
        "| run | checkpoint (env steps) | episodes | attempts | 1st attempt solves its puck "
        "| later attempts solve theirs | stalled (goal puck moved < 5 mm) | arm ends at the "
        "gripper box's edge | knocks a solved puck off | pucks solved at some point / at the "
        "end | pucks at a rim at the end | final / passive | host |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def _later_rounds_mean(row: dict, key: str) -> float:
    """The mean of ``key`` over a timing row's rounds but the first (it may still compile)."""
    later = row["rounds"][1:] or row["rounds"]
    return sum(r[key] for r in later) / len(later)


def smorl_compile() -> list[str]:
    data = _load("smorl_update_speed_compile.json")
    if data is None:
        return _missing("smorl_update_speed_compile.json")
    parts = []
    for row in data["results"]:
        eager, compiled = (_later_rounds_mean(row, f"{k}_update_ms") for k in ("eager", "compiled"))
        parts.append(
            f"{row['policy']} {eager:.1f} -> {compiled:.1f} ms ({row['speedup']:.2f}x; compiling "
            f"took {row['compile_s']:.0f} s; loss terms within {row['max_rel_diff_loss_terms']:.1e}"
            f" relative, gradients within {row['max_rel_diff_grad_norm']:.1e} of their norm)"
        )
    return [
        f"**SMORL `--compile`** (`torch.compile` of the SAC loss forward; one update at batch "
        f"{data['results'][0]['batch_size']}, {data['n_objects']} objects, eager and compiled "
        f"alternated, one other job on the 2 cores), {_run(data)}: " + "; ".join(parts) + ".",
        "",
    ]


def smorl_bf16() -> list[str]:
    data = _load("smorl_update_bf16.json")
    if data is None:
        return _missing("smorl_update_bf16.json")
    parts = []
    for row in data["results"]:
        fp32, bf16 = (_later_rounds_mean(row, f"{k}_update_ms") for k in ("fp32", "bf16"))
        parts.append(
            f"batch {row['batch_size']}: {fp32:.1f} -> {bf16:.1f} ms ({row['speedup']:.2f}x; loss "
            f"terms within {row['max_rel_diff_loss_terms']:.1e} relative, gradients within "
            f"{row['max_rel_diff_grad_norm']:.1e} of their norm)"
        )
    return [
        f"**SMORL `--bf16`** (the SAC loss forward under CPU bf16 autocast; one "
        f"{'compiled ' if data['results'][0]['compiled'] else ''}update, {data['n_objects']} "
        f"objects, fp32 and bf16 alternated, one other job on the 2 cores; off by default: on 1 "
        f"object the critic of the bf16 run diverged where fp32 learned to push, see the `_bf16` "
        f"run in the SMORL table), {_run(data)}: " + "; ".join(parts) + ".",
        "",
    ]


def slot_matching() -> list[str]:
    """Eq. 7's match of a puck's learned slot against the gripper's distance to the puck."""
    plain, held = _load("slot_matching.json"), _load("slot_matching_permanence.json")
    if plain is None:
        return _missing("slot_matching.json")
    runs = [("as encoded", plain)] + ([] if held is None else [("SlotPermanence", held)])
    lines = [
        "**Occlusion and the matching reward** (visual SMORL: a puck goal is rewarded only while "
        "a present slot matches the goal puck's `what`; scripted pushes into a puck, "
        f"{plain['episodes']} episodes of {plain['steps']} steps, 2 pucks, the committed encoder, "
        f"`--slot-presence objects`, alpha {plain['alpha']:g}; share of (frame, puck) pairs "
        "matched, by the gripper's xy distance to the puck), "
        + ", ".join(f"`{d['command']}`" for _, d in runs)
        + ":",
        "",
        "| gripper-puck distance (m) | pairs | puck pixels in view (median) | "
        + " | ".join(f"matched, {name}" for name, _ in runs)
        + " |",
        "|---|---|---|" + "---|" * len(runs),
    ]
    for i, band in enumerate(plain["bands"]):
        lo, hi = band["band_m"]
        span = f">= {lo:g}" if hi == float("inf") else f"{lo:g}-{hi:g}"
        lines.append(
            f"| {span} | {band['n']} | {band['puck_pixels_visible_median']:g} | "
            + " | ".join(f"{d['bands'][i]['matched']:.2f}" for _, d in runs)
            + " |"
        )
    lines += [
        "",
        "Seen from the top, the gripper hides the puck it pushes, so without help eq. 7 gives "
        "`r_no_goal` (its worst reward) on most pushing steps; `SlotPermanence` (`--slot-"
        "permanence`) holds the vanished slot as it last was.",
        "",
    ]
    return lines


def _other_visual_runs(runs: list[dict], shown: dict) -> str:
    """`` Other visual 2-object runs: name (env steps) last ratio (best ...); ...`` or ``""``."""
    others = [
        r
        for r in runs
        if r["representation"] == "slots" and r["n_objects"] == 2 and r["name"] != shown["name"]
    ]
    parts = [
        f"{r['name']} ({r['env_steps']:,} env steps{', partial' if r['partial'] else ''}"
        f"{', started from the networks of another run (--init-from)' if r.get('init_from') else ''}) "
        f"{r['last_ratio_to_passive']:.2f} (best "
        f"{min(x for _, x in r['ratio_to_passive_per_eval']):.2f})"
        for r in others
    ]
    return f" Other visual 2-object runs: {'; '.join(parts)}." if parts else ""


def _longest_run(runs: list[dict], **match) -> dict | None:
    """The ground-truth SMORL run (goal attention) matching ``match`` with the most updates."""
    match = {"representation": "gt", "workspace": "table", "rim_clamp": False, **match}
    if match.get("policy") == "attention":
        match.setdefault("aggregation", "attention")
    # runs collected before the options existed
    defaults = {"workspace": "table", "rim_clamp": False}
    found = [r for r in runs if all(r.get(k, defaults.get(k)) == v for k, v in match.items())]
    return max(found, key=lambda r: r["updates"], default=None)


def _seed_files() -> list[Path]:
    return _tracked(RESULTS.rglob("seeds.json"))


def _seed_stats(name: str) -> dict | None:
    """Run group ``name``'s statistics at its largest budget in a committed ``seeds.json``
    (``benchmarks/cai_rl_seeds.py``: ``groups[name]["at"][budget]``), with ``budget`` and the
    ``seeds`` that reached it added; ``None`` if no file has the group."""
    for path in _seed_files():
        _READ.add(path)
        group = json.loads(path.read_text()).get("groups", {}).get(name)
        if group and group.get("at"):  # benchmarks/cai_rl_seeds.py: per budget
            budget = max(group["at"], key=float)
            seeds = [
                s["seed"] for s in group.get("seeds", []) if s["success"].get(budget) is not None
            ]
            stats = {**group["at"][budget], "budget": budget, "seeds": seeds}
        elif group and "iqm" in group:  # benchmarks/smorl_seeds.py: the final evaluation
            steps = group.get("final_env_steps") or [float("nan")]
            seeds = [int(str(s).removeprefix("seed")) for s in group.get("seeds", [])]
            stats = {**group, "budget": min(steps), "seeds": seeds}
        else:
            continue
        return stats if stats["n_seeds"] > 1 else None  # one seed: the run's own figures
    return None


def _seed_cell(s: dict | None) -> str:
    """``IQM [low, high] (n seeds, k partial; per seed ...)``; one seed: its value alone."""
    if s is None:
        return "-"
    partial = s.get("n_partial", 0)
    if s["n_seeds"] == 1:
        return f"{s['per_seed'][0]:.2f} (1 seed{', partial' if partial else ''})"
    return (
        f"{s['iqm']:.2f} [{s['iqm_ci'][0]:.2f}, {s['iqm_ci'][1]:.2f}] (n {s['n_seeds']}, "
        f"{partial} partial; per seed {', '.join(f'{v:.2f}' for v in s['per_seed'])})"
    )


def seeds_of(topic: str, unit: str):
    """A section with the ``seeds.json`` files under ``benchmarks/results/<topic>/``, whose
    budgets count ``unit``."""

    def section() -> list[str]:
        return seeds([p for p in _seed_files() if p.is_relative_to(RESULTS / topic)], unit)

    return section


def seeds(files: list[Path], unit: str = "episodes") -> list[str]:
    """Each ``seeds.json``: every run group's IQM and 95 % interval over seeds (per budget)."""
    lines = []
    for path in files:
        _READ.add(path)
        data = json.loads(path.read_text())
        groups = data.get("groups", {})
        budgets = sorted({b for g in groups.values() for b in g.get("at", {})}, key=float)
        if not budgets:
            lines += _final_seeds(path, data)
            continue
        lines += [
            f"**Over seeds** (`{path.relative_to(RESULTS)}`: {data.get('statistic', 'IQM')}; "
            f"IQM [95 % interval] (n: seeds, of which partial: stopped before the budget), "
            f"{_run(data)}:",
            "",
            "| run group | " + " | ".join(f"at {float(b):,.0f} {unit}" for b in budgets) + " |",
            "|---|" + "---|" * len(budgets),
        ]
        for name, group in groups.items():
            cells = []
            for b in budgets:
                s = group.get("at", {}).get(b)
                cells.append(_seed_cell(s))
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
            for part, label in (("tuning", "tuning seeds"), ("held_out", "held-out seeds")):
                if part in group and "held_out" in group:
                    members = ", ".join(map(str, group[part]["seeds"]))
                    cells = [_seed_cell(group[part]["at"].get(b)) for b in budgets]
                    lines.append(f"| {name}, {label} {members} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def _final_seeds(path: Path, data: dict) -> list[str]:
    """A ``seeds.json`` of final values (``benchmarks/smorl_seeds.py``): a row per run group."""
    rows = []
    for name, g in data.get("groups", {}).items():
        if "iqm" not in g:
            continue
        steps = ", ".join(f"{s:,}" for s in g.get("final_env_steps", []))
        rows.append(
            f"| {name} | {', '.join(map(str, g.get('seeds', [])))} | {steps} | "
            f"{g['iqm']:.2f} [{g['iqm_ci'][0]:.2f}, {g['iqm_ci'][1]:.2f}] | "
            f"{', '.join(f'{v:.2f}' for v in g['per_seed'])} |"
        )
    if not rows:
        return []
    return [
        f"**Over seeds** (`{path.relative_to(RESULTS)}`: {data.get('metric', 'final value')}; "
        f"{data.get('statistics', 'IQM')}), {_run(data)}:",
        "",
        "| run group | seeds | env steps | IQM [95 % interval] | per seed |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ]


def other_results() -> list[str]:
    """The results JSONs no section reads: their command and host, so none goes unlisted."""
    found = _tracked({*RESULTS.glob("*.json"), *RESULTS.glob("*/*.json")} - _READ)
    rows = []
    for path in found:
        data = json.loads(path.read_text())
        if not isinstance(data, dict) or "command" not in data:
            continue
        rows.append(
            f"- [`{path.relative_to(RESULTS)}`](../{path.relative_to(ROOT).as_posix()}): {_run(data)}"
        )
    return rows + [""] if rows else []


def _per_seed(values: dict[int, float]) -> str:
    """``"0.98, 0.38 (seeds 0, 1)"``: one final value per seed."""
    seeds = sorted(values)
    return (
        ", ".join(f"{values[s]:.2f}" for s in seeds)
        + f" (seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))})"
    )


def _iqm(stats: dict, unit: str = "episodes") -> str:
    low, high = stats["iqm_ci"]
    per_seed = dict(zip(stats.get("seeds") or range(len(stats["per_seed"])), stats["per_seed"]))
    partial = stats.get("n_partial", 0)
    note = f" ({partial} stopped earlier: their last evaluation)" if partial else ""
    return (
        f"IQM {stats['iqm']:.2f} [{low:.2f}, {high:.2f}] over {stats['n_seeds']} seeds at "
        f"{float(stats['budget']):,.0f} {unit}{note}; per seed {_per_seed(per_seed)}"
    )


def _cai_runs(name: str, env: str = "FetchPickAndPlace") -> list[dict]:
    data = _load("cai_rl/summary.json") or {"runs": []}
    return [r for r in data["runs"] if r["env"] == env and _run_folder(r) == name]


def _cai_success(name: str) -> str:
    """Success of preset ``name`` at its last evaluation, over its seeds (IQM where recorded)."""
    stats = _seed_stats(name)
    if stats is not None:
        return _iqm(stats)
    runs = _cai_runs(name)
    if not runs:
        return "not run yet"
    episodes = {r["episodes"] for r in runs}
    at = f"{min(episodes):,}" + ("" if len(episodes) == 1 else f"-{max(episodes):,}")
    best = max(r["best_success_rate"] for r in runs)
    reached = sum(r["episodes_to_0.9"] is not None for r in runs)
    return (
        f"{_per_seed({r['seed']: r['last_success_rate'] for r in runs})} at {at} episodes"
        f"{' (partial)' if any(r['partial'] for r in runs) else ''}; best {best:.2f}"
        + (f"; 0.9 reached on {reached} of {len(runs)}" if len(runs) > 1 else "")
    )


def _eval_200(variant: str) -> str:
    data = _load("cai_rl/FetchPickAndPlace/eval_200.json") or {"runs": []}
    for r in data["runs"]:
        if r["variant"] == variant:
            low, high = r["success_95ci"]
            return f"{r['success_rate']:.3f} [{low:.2f}, {high:.2f}]"
    return "-"


PRESETS = ROOT / "examples" / "presets"


def _preset_command(example: str, name: str, runs: str) -> str:
    """The one command that reproduces results folder ``runs/name``: its preset, or (until the
    preset file exists) where the run's own flags are."""
    command = f"`python examples/{example}.py --preset {name} --seed K`"
    if _tracked([PRESETS / example / f"{name}.json"]):
        return command
    seed = next(iter(sorted((RESULTS / runs / name).glob("seed*/command.txt"))), None)
    where = f"`{seed.relative_to(ROOT)}`" if seed else "the run's `command.txt`"
    return f"{command} (preset being added; until then the flags in {where})"


def _cai_command(name: str) -> str:
    return _preset_command("cai_ddpg_her", name, "cai_rl/FetchPickAndPlace")


def _smorl_command(name: str) -> str:
    return _preset_command("smorl", name, "smorl")


def _smorl_run(name: str) -> dict | None:
    data = _load("smorl/summary.json") or {"runs": []}
    return next((r for r in data["runs"] if r["name"] == name), None)


def _smorl_ratio(name: str) -> str:
    """Final distance / passive of SMORL preset ``name``: the larger evaluation where there is
    one (ratio ± SE), else the run's last evaluation."""
    stats = _seed_stats(name)
    if stats is not None:
        return _iqm(stats, "env steps")
    run = _smorl_run(name)
    if run is None:
        return "not run yet"
    ood = _load(f"smorl/{name}/seed{run['seed']}/ood.json") or {"results": {}}
    ev = ood["results"].get(str(run["n_objects"]))
    if ev is not None:
        return (
            f"{_ratio_with_error(ev)} at {ood['checkpoint_env_steps']:,} env steps "
            f"(seed {run['seed']})"
        )
    return (
        f"{run['last_ratio_to_passive']:.2f} at {run['env_steps']:,} env steps "
        f"(seed {run['seed']}, {run['eval_episodes']} episodes)"
    )


def _detection(env: str) -> tuple[str, str]:
    """(paper, ours) CAI AUC / AP / F1 on ``env`` from ``influence_detection*.json``."""
    data = _load("influence_detection.json")
    if data is None:
        return "-", "not measured yet"
    result = data["envs"][env]
    paper = result.get("paper_table1_auc_ap_f1", {}).get("cai")
    m = result["metrics"]["cai"]
    ours = f"AUC {m['auc']:.3f}, AP {m['ap']:.3f}, F1 {m['f1']:.3f} (seed 0"
    for path in sorted(RESULTS.glob("influence_detection_seed*/influence_detection.json")):
        other = json.loads(path.read_text())
        o = other["envs"][env]["metrics"]["cai"]
        ours += f"; seed {other.get('seed', path.parent.name[-1])}: AUC {o['auc']:.3f}, AP {o['ap']:.3f}"
    shown = "-" if paper is None else "AUC {:.2f}, AP {:.2f}, F1 {:.2f}".format(*paper)
    return shown, ours + ")"


def _intrinsic(name: str = "intrinsic-first8-m1-spectral") -> str:
    path = RESULTS / "cai_rl" / "FetchPickAndPlace" / name / "seed0" / "progress.csv"
    if not path.exists():
        return "not run yet"
    with path.open() as f:
        rows = list(csv.DictReader(f))
    at = next((r for r in rows if int(r["episodes"]) >= 2000), rows[-1])
    last = rows[-1]
    return (
        f"moved {float(at['object_moved']):.2f}, lifted {float(at['object_lifted']):.2f} at "
        f"{int(at['episodes']):,} episodes; moved {float(last['object_moved']):.2f}, lifted "
        f"{float(last['object_lifted']):.2f} at {int(last['episodes']):,}, where the run "
        "stopped (seed 0)"
    )


def _ood() -> str:
    two, one = _smorl_run("gt_attention_2obj_70k"), _smorl_run("gt_attention_1obj_80k")
    ood = _load("smorl/gt_attention_2obj_70k/seed0/ood.json")
    if two is None or one is None or ood is None:
        return "not run yet"
    on_one = ood["results"]["1"]
    return (
        f"2-object policy on 1 object {on_one['ratio_to_passive']:.2f} of passive "
        f"({on_one['eval_episodes']} episodes); the 1-object policy "
        f"{one['last_ratio_to_passive']:.2f} (seed 0)"
    )


def _discovery() -> str:
    pixel = _load("object_discovery.json")
    if pixel is None:
        return "not measured yet"
    res = pixel["results"]
    parts = [f"pixel model {res['pixel_model']['fg_ari']:.3f}"]
    for name in ("dinosaur", "video"):
        data = _load(f"object_discovery_{name}.json")
        if data is not None:
            parts.append(f"{data['model']} {data['results'][data['results_key']]['fg_ari']:.3f}")
    shown = (
        "image FG-ARI on the committed easy scene: "
        + ", ".join(parts)
        + f" (block pattern {res['block_pattern']['fg_ari']:.3f})"
    )
    textured = _load("object_discovery_textured.json")
    if textured is not None:
        found = [
            f"{model.replace('_', ' ')} {r['fg_ari']:.3f}"
            for model, r in textured["results"].items()
            if r.get("fg_ari") is not None
        ]
        shown += "; on the textured scene: " + (", ".join(found) or "not measured yet")
    return shown


def _slot_encoder() -> str:
    data = _load("object_discovery.json")
    if data is None:
        return "not measured yet"
    res = data["results"][data["results_key"]]
    return (
        f"FG-ARI {res['fg_ari']:.3f}, `where` within {res['where_error_px']:.2f} px (mean), "
        f"`what` re-identifies a puck in {100 * res['what_reid']:.0f} % of frames, on held-out "
        "episodes of the easy scene (2-4 pucks)"
    )


def claims() -> list[str]:
    """The README's "Reproduce the papers" table: a row per headline claim of REFERENCE.md."""
    pnp_paper, pnp = _detection("FetchPickAndPlace")
    slide_paper, slide = _detection("Slide1D")
    detect = "`python benchmarks/influence_detection.py [--seed K]`"
    rows = [
        # claim, the paper's figure (REFERENCE.md, sections 1-3), ours, the command
        ("CAI: influence detection, FetchPickAndPlace", pnp_paper, pnp, detect),
        ("CAI: influence detection, 1-D slide", slide_paper, slide, detect),
        (
            "DDPG+HER reaches 95 % success (FetchPickAndPlace)",
            "~30,000 episodes",
            _cai_success("her-per-update-targets"),
            _cai_command("her-per-update-targets"),
        ),
        (
            "CAI-all reaches 95 % success",
            "~3,000 episodes (10x fewer)",
            _cai_success("all-cheap-m0.25-first8")
            + "; with bf16 scoring "
            + _cai_success("all-cheap-m0.25-first8-score-bf16")
            + "; with the release's other options (bonus of C(s_t), normalisers from replay "
            + "batches, xavier init, separate Adams) "
            + _cai_success("all-cheap-m0.25-first8-release-options"),
            _cai_command("all-cheap-m0.25-first8")
            + ", "
            + _cai_command("all-cheap-m0.25-first8-release-options"),
        ),
        (
            "CAI-bonus: sample efficiency over HER",
            "~2x; to 60 % 4x faster than lambda = 0",
            _cai_success("bonus-cheap-m0.25-first8")
            + f"; 200 more test episodes {_eval_200('bonus')} against HER's {_eval_200('her')}",
            _cai_command("bonus-cheap-m0.25-first8"),
        ),
        (
            "CAI-act: sample efficiency over HER",
            "~2x",
            _cai_success("act-cheap-m0.25-first8-score-bf16")
            + f"; 200 more test episodes {_eval_200('act')}",
            _cai_command("act-cheap-m0.25-first8-score-bf16"),
        ),
        (
            "CAI-P: over HER and PER",
            "~4x over HER; 1.5-2.5x faster than PER to 60 %",
            _cai_success("prio-cheap-m0.25-first8")
            + f"; 200 more test episodes {_eval_200('prio')}; PER "
            + _cai_success("per"),
            _cai_command("prio-cheap-m0.25-first8"),
        ),
        (
            "Intrinsic CAI only: moves, then lifts the object",
            "moves it ~80 % of the time after 2,000 episodes; lifts after ~4,000",
            _intrinsic(),
            _cai_command("intrinsic-first8-m1-spectral"),
        ),
        (
            "SMORL (ground truth) rearranges 3 objects (final distance / passive)",
            "solves 3-4 objects",
            _smorl_ratio("gt_attention_3obj_reachable_rimclamp_150k")
            + "; with the authors' settings and evaluation protocol "
            + _smorl_ratio("authors"),
            _smorl_command("gt_attention_3obj_reachable_rimclamp_150k")
            + ", "
            + _smorl_command("authors"),
        ),
        (
            "Flat SAC+HER struggles at 3 objects",
            "matches SMORL at 2, struggles at 3, passive at 4",
            _smorl_ratio("gt_flat_3obj_reachable_rimclamp_150k")
            + "; with the authors' env and evaluation protocol (our flat networks) "
            + _smorl_ratio("authors_flat"),
            _smorl_command("gt_flat_3obj_reachable_rimclamp_150k")
            + ", "
            + _smorl_command("authors_flat"),
        ),
        (
            "SMORL from images, 2 objects",
            "beats RIG and Skew-Fit, below ground truth",
            _smorl_ratio("slots_attention_2obj_rimclamp_objects_perobject_hold20_scalornet_150k")
            + "; ground truth "
            + _smorl_ratio("gt_attention_2obj_70k"),
            _smorl_command("slots_attention_2obj_rimclamp_objects_perobject_hold20_scalornet_150k"),
        ),
        (
            "SMORL out of distribution: trained on 2 objects, run on 1",
            "as good as a policy trained on 1",
            _ood(),
            _smorl_command("gt_attention_2obj_70k")
            + ", then `python benchmarks/smorl_eval_ood.py RUN_DIR`",
        ),
        (
            "A slot encoder for SMORL: slots with a position and a re-identifying appearance",
            "SCALOR in the paper; any encoder meeting the requirements",
            _slot_encoder(),
            "`python examples/pretrain_slots.py --preset slots --logdir runs/slots`, then "
            "`python benchmarks/object_discovery.py --checkpoint runs/slots/slots.pt`",
        ),
        (
            "DINOSAUR / VideoSAUR: feature reconstruction finds objects",
            "MOVi-E video FG-ARI 73.9 (VideoSAUR); not reproducible here (no datasets)",
            _discovery(),
            "`python benchmarks/object_discovery.py`"
            + (
                ", `python benchmarks/object_discovery_textured.py`"
                if (RESULTS / "object_discovery_textured.json").exists()
                else ""
            ),
        ),
    ]
    return [
        CLAIMS_START,
        "",
        "| claim | paper | ours | command |",
        "|---|---|---|---|",
        *(f"| {claim} | {paper} | {ours} | {command} |" for claim, paper, ours, command in rows),
        "",
        CLAIMS_END,
    ]


def figures(*patterns: str):
    """A section listing the PNGs under ``benchmarks/results`` that match ``patterns``."""

    def section() -> list[str]:
        found = _tracked(p for pattern in patterns for p in RESULTS.glob(pattern))
        links = [
            f"[`{p.relative_to(RESULTS)}`](../{p.relative_to(ROOT).as_posix()})" for p in found
        ]
        return [f"Figures: {', '.join(links)}.", ""] if links else []

    return section


#: docs/results.md: a heading per topic and the sections under it.
TOPICS = (
    (
        "Causal action influence",
        (
            influence_detection,
            influence_detection_other_seeds,
            influence_detection_slots,
            figures("influence_detection.png", "influence_detection_seed*/*.png"),
            scoring_speed,
            scoring_speed_other_hosts,
            model_update,
            model_update_other_hosts,
            variance_head,
            sampler_speed,
            tanh_speed,
            compute_bound,
        ),
    ),
    (
        "CAI in RL",
        (
            seeds_of("cai_rl", "episodes"),
            cai_rl,
            figures("cai_rl/*.png", "cai_rl/*/seeds.png", "cai_rl/*/*/seeds.png"),
            cai_rl_eval,
            cai_episode_cost,
            cai_episode_cost_cheap,
            cai_episode_cost_m05,
            cai_episode_cost_first8,
            cai_episode_cost_score_bf16,
            cai_episode_cost_sigmoid_tanh,
        ),
    ),
    (
        "Object discovery",
        (
            object_discovery,
            object_discovery_textured,
            figures("object_discovery*.png", "slots/slots.png", "slots/*/slots.png"),
            slot_presence,
        ),
    ),
    (
        "SMORL",
        (
            seeds_of("smorl", "env steps"),
            smorl,
            figures("smorl/*.png"),
            slot_matching,
            smorl_final_evals,
            smorl_eval_traces,
            smorl_compile,
            smorl_bf16,
        ),
    ),
    (
        "Environments and collectors",
        (
            env_throughput,
            figures("fetch_rot_table_*.png", "multi_object_rearrange_*.png"),
            collector_scaling,
        ),
    ),
)


def render() -> str:
    """The whole of ``docs/results.md``."""
    lines = [
        "# Measured results",
        "",
        "<!-- generated by python scripts/results_docs.py from benchmarks/results/: do not edit -->",
        "",
        "Every figure below is read from a committed file under `benchmarks/results/`, written by "
        "the `benchmarks/` script named beside it, with the host it ran on. Run folders are "
        "written relative to `$RUNS`, the folder that holds your runs (for example `runs`). "
        "The history of each topic (what was tried, and why) is in "
        "`benchmarks/results/<topic>/README.md`.",
        "",
    ]
    _READ.clear()
    for title, sections in TOPICS:
        lines += [f"## {title}", ""]
        for section in sections:
            lines += section()
    other = other_results()
    if other:
        lines += ["## Other results", "", "Not summarised here yet; each file has the figures.", ""]
        lines += other
    while lines[-1] == "":
        lines.pop()
    return "\n".join(lines) + "\n"


def _replace_block(text: str, start: str, end: str, block: list[str], name: str) -> str:
    if start not in text or end not in text:
        sys.exit(f"{name} lacks the {start} ... {end} markers")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return head + "\n".join(block) + tail


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if the docs are stale")
    parser.add_argument(
        "--fix-paths", action="store_true", help="rewrite machine paths in benchmarks/results"
    )
    args = parser.parse_args()
    if args.fix_paths:
        for path in fix_paths():
            print(f"rewrote {path.relative_to(ROOT)}")
    readme = README.read_text()
    outputs = {
        README: _replace_block(readme, CLAIMS_START, CLAIMS_END, claims(), "README.md"),
        DOCS: render(),
    }
    stale = [p for p, new in outputs.items() if not p.exists() or p.read_text() != new]
    if args.check:
        if stale:
            names = " and ".join(str(p.relative_to(ROOT)) for p in stale)
            sys.exit(f"{names} out of date: run python scripts/results_docs.py")
        return
    for path in stale:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(outputs[path])


if __name__ == "__main__":
    main()
