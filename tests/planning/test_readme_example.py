"""The README's "Planning with your own world model" example runs and prints what it says."""
from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"


def test_the_readme_planning_example_runs_and_reaches_its_goal():
    text = README.read_text()
    section = text[text.index("### Planning with your own world model"):]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    promised = re.search(r"print\(.*\)\s+# (.*)\n", code).group(1)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README.md", "exec"), {"__name__": "readme_example"})
    assert out.getvalue().strip() == promised
