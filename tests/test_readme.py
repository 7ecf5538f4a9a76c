"""The README's composition snippets run as written, in order."""

import re
import subprocess
import sys
from pathlib import Path

README = Path(__file__).parents[1] / "README.md"


def test_readme_python_snippets_run():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README.md has no python snippet"
    namespace: dict = {}  # later snippets build on earlier ones, as a reader would
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)  # noqa: S102


def test_readme_measured_section_matches_result_files():
    """The README's figures are generated from benchmarks/results/, never typed by hand."""
    script = README.parent / "scripts" / "readme_results.py"
    done = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
