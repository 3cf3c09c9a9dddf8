"""Every Python snippet in the README runs (in a temporary folder)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SNIPPETS = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_a_python_example() -> None:
    assert SNIPPETS


@pytest.mark.slow
# The story's fit is short on purpose (30 evaluations) and says so with this warning.
@pytest.mark.filterwarnings("ignore::tracker.training.NotConvergedWarning")
@pytest.mark.parametrize("code", SNIPPETS, ids=[f"snippet{i}" for i in range(len(SNIPPETS))])
def test_readme_snippet_runs(code: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                             capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(README), "exec"), {"__name__": "__readme__"})
    out = capsys.readouterr().out
    # The Python story ends by printing the evaluation; every metric must be a finite number.
    values = re.findall(r"error:\s+([-+0-9.naninf]+)", out)
    assert len(values) >= 3, out
    assert all(float(v) == float(v) and abs(float(v)) < 1e6 for v in values), out
