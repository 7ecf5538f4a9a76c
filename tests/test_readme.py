"""The README's snippets run as written; the docs are generated, fresh and free of machine paths."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
RESULTS = ROOT / "benchmarks" / "results"

#: Absolute paths of the machines that ran things (home folders, /tmp, the checkout).
MACHINE_PATH = re.compile(r"(?<![\w.$])(?:/root/|/home/|/tmp/|/Users/|/work/|~/)")
#: The marks that once stood for hosts; the docs name each result's host instead.
HOST_MARKS = re.compile("[\u2020\u2021\u00a7]")


def test_readme_python_snippets_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README.md has no python snippet"
    namespace: dict = {}  # later snippets build on earlier ones, as a reader would
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)  # noqa: S102


def test_readme_is_short():
    lines = len(README.read_text().splitlines())
    assert lines <= 200, f"README.md has {lines} lines: move details to docs/"


def test_docs_match_result_files():
    """docs/results.md and the README's results table are generated from benchmarks/results/."""
    script = ROOT / "scripts" / "results_docs.py"
    done = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def _committed_text_files(*paths: Path) -> list[Path]:
    try:
        listed = subprocess.run(
            ["git", "ls-files", "-z", "--", *map(str, paths)],
            cwd=ROOT,
            capture_output=True,
            check=True,
        ).stdout.decode()
        files = [ROOT / name for name in listed.split("\0") if name]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout
        files = [f for p in paths for f in ([p] if p.is_file() else p.rglob("*")) if f.is_file()]
    files = [f for f in files if f.exists()]
    # the docs are checked even before they are first committed
    files += [f for f in DOCS.rglob("*") if f.is_file() and f not in files]
    return [f for f in files if b"\0" not in f.read_bytes()[:8192]]


def test_machine_path_pattern():
    assert MACHINE_PATH.search("--logdir /root/torchrl_oc_runs/cai_rl/FetchPush/her/seed0")
    assert MACHINE_PATH.search('"encoder": "/work/main/benchmarks/results/slots/slots.pt"')
    assert MACHINE_PATH.search("see ~/torchrl_oc_runs/smorl_v8/")
    assert not MACHINE_PATH.search("--logdir $RUNS/cai_rl/FetchPush/her/seed0 runs/demo")
    assert not MACHINE_PATH.search("https://github.com/home/x benchmarks/results/tmp/x")


def test_no_machine_paths_or_host_marks_in_committed_text():
    files = _committed_text_files(README, DOCS, RESULTS)
    assert README in files and len(files) > 100
    found = []
    for path in files:
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if MACHINE_PATH.search(line):
                found.append(f"{path.relative_to(ROOT)}:{number}: {line.strip()[:120]}")
    assert not found, (
        "machine paths in committed files (write run folders as $RUNS/..., or run "
        "python scripts/results_docs.py --fix-paths):\n" + "\n".join(found[:20])
    )
    for path in (README, *DOCS.rglob("*.md")):
        marks = HOST_MARKS.findall(path.read_text())
        assert not marks, f"{path.relative_to(ROOT)} uses host marks {set(marks)}: name the host"


def test_readme_presets_exist():
    """Every ``--preset NAME`` the README gives is a preset file, unless it says it is being added."""
    presets = ROOT / "examples" / "presets"
    for line in README.read_text().splitlines():
        for cell in line.split(" | "):
            if "preset being added" in cell:
                continue
            for example, name in re.findall(r"examples/(\w+)\.py [^`]*--preset ([\w.-]+)", cell):
                assert (presets / example / f"{name}.json").exists(), (
                    f"README.md runs {example}.py --preset {name}, but "
                    f"examples/presets/{example}/{name}.json does not exist"
                )
