"""Write the README's "Measured" section from the committed files under benchmarks/results/.

Every figure in the README comes from this script, never from a hand-typed number::

    python scripts/readme_results.py          # rewrite the section in README.md
    python scripts/readme_results.py --check  # exit 1 if README.md is out of date

A result file that does not exist yet is listed as "not measured yet".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
README = ROOT / "README.md"
START, END = "<!-- results:start -->", "<!-- results:end -->"


def _load(name: str) -> dict | None:
    path = RESULTS / name
    return json.loads(path.read_text()) if path.exists() else None


def _missing(name: str) -> list[str]:
    return [f"_`benchmarks/results/{name}`: not measured yet._", ""]


def influence_detection() -> list[str]:
    data = _load("influence_detection.json")
    if data is None:
        return _missing("influence_detection.json")
    lines = [
        "**Influence detection** (held-out transitions; paper values in parentheses), "
        f"`{data['command']}`:",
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
        data = json.loads(path.read_text())
        parts = [
            f"{env} CAI AUC {r['metrics']['cai']['auc']:.3f} / AP {r['metrics']['cai']['ap']:.3f}"
            for env, r in data["envs"].items()
        ]
        lines.append(f"- `{data['command']}`: " + "; ".join(parts) + ".")
    return ["Other seeds:", "", *lines, ""] if lines else []


def scoring_speed() -> list[str]:
    data = _load("cai_scoring_speed.json")
    if data is None:
        return _missing("cai_scoring_speed.json")
    best, err = data["best"], data["bf16_vs_fp32"]
    memory = {row["dtype"]: row["peak_increase_mib"] for row in data["memory_100k_states"]}
    return [
        f"**CAI scoring speed** (K=32, 4x256 tanh model, 2 CPU cores), `{data['command']}`: "
        f"fp32 {best['fp32']['best_states_per_s']:,.0f} states/s, "
        f"bf16 {best['bf16']['best_states_per_s']:,.0f} states/s "
        f"(goal {data['goal_states_per_s']:,}); bf16 vs fp32 score error max "
        f"{err['max_abs_error']:.4f}, mean {err['mean_abs_error']:.5f} nats; peak memory for 100k "
        f"states +{memory.get('fp32', float('nan')):.0f} MiB (fp32), "
        f"+{memory.get('bf16', float('nan')):.0f} MiB (bf16).",
        "",
    ]


def env_throughput() -> list[str]:
    data = _load("env_throughput.json")
    if data is None:
        return _missing("env_throughput.json")
    lines = [
        f"**Env throughput** (one process, random actions), `{data['command']}`:",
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


def cai_rl() -> list[str]:
    data = _load("cai_rl/summary.json")
    if data is None:
        return _missing("cai_rl/summary.json")
    lines = [
        "**CAI in RL** (`examples/cai_ddpg_her.py`, one seed each; success of deterministic test "
        "episodes; curves in `benchmarks/results/cai_rl/`), "
        + ", ".join(f"`{c}`" for c in data.get("commands", [data.get("command")]))
        + ":",
        "",
        "| env | variant | CAI model | targets | episodes | last success | best | to 0.6 "
        "| to 0.9 | moved / lifted (last) | s / episode |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for run in data["runs"]:
        mult = run.get("cai_multiplier", -1)
        cai = "-"
        if run["variant"] not in ("her", "per"):
            precision = "bf16" if run.get("cai_bf16", True) else "fp32"
            steps = "paper" if mult < 0 else f"{mult:g}"
            cai = f"x{steps} {precision} {run.get('cai_variance_head', 'shared')}"
        targets = "per update" if run.get("target_update") == "update" else "per episode"
        episodes = f"{run['episodes']}" + (
            f" of {run['target_episodes']} (partial)" if run["partial"] else ""
        )
        lines.append(
            f"| {run['env']} | {run['variant']} | {cai} | {targets} | {episodes} | "
            f"{_fmt(run['last_success_rate'])} | {_fmt(run['best_success_rate'])} | "
            f"{_fmt(run['episodes_to_0.6'], '.0f')} | {_fmt(run['episodes_to_0.9'], '.0f')} | "
            f"{_fmt(run['last_object_moved'])} / {_fmt(run['last_object_lifted'])} | "
            f"{_fmt(run['s_per_episode'])} |"
        )
    lines += [
        "",
        "_CAI model_: model updates per new transition after the first training call (REFERENCE "
        "gives 4 for `all` / `act` and 2 otherwise; the authors' released CAI-all config uses 2), "
        "the training precision, and the variance head (`shared`, or the release's spectral-norm "
        "head, `spectral`). _targets_: soft target updates after every DDPG update (the "
        "release) or once per episode. "
        "_moved / lifted_: share of test episodes in which the object moved > 5 cm / rose > 5 cm. "
        "_s / episode_ is the run's wall-clock over its episodes (collection, updates, CAI model "
        "training and rescoring, evaluation), measured while two or three runs shared the 2 cores.",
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
        f"`{data['command']}`: sample {ms('cai_sample')} (uniform sampler {ms('random_sample')}); "
        f"after a 50-step priority update (re-rank) {ms('cai_sample_after_update')}.",
        "",
    ]


def model_update() -> list[str]:
    data = _load("cai_model_update.json")
    if data is None:
        return _missing("cai_model_update.json")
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
        f"transitions, {data['threads']} thread), `{data['command']}`:",
        "",
        "| training | ms / update | held-out NLL | AUC / AP (fp32 scoring) | AUC / AP (bf16 scoring) |",
        "|---|---|---|---|---|",
        *rows,
        "",
    ]


def render() -> str:
    lines = [START, ""]
    for section in (
        influence_detection,
        influence_detection_other_seeds,
        scoring_speed,
        model_update,
        sampler_speed,
        cai_rl,
        env_throughput,
    ):
        lines += section()
    lines.append(END)
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail if README.md is stale")
    args = parser.parse_args()
    text = README.read_text()
    if START not in text or END not in text:
        sys.exit(f"README.md lacks the {START} ... {END} markers")
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    new = head + render() + tail
    if args.check:
        if new != text:
            sys.exit("README.md's Measured section is stale: run python scripts/readme_results.py")
        return
    README.write_text(new)


if __name__ == "__main__":
    main()
