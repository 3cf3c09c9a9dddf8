"""The ``volpose`` command line: help, usage errors and the exit-code contract."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tracker.cli import build_parser, main


def test_help_lists_verbs(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    assert "synth" in capsys.readouterr().out


def test_unknown_verb_is_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-verb"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def test_missing_input_file_exits_2_without_traceback(tmp_path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "tracker.cli", "synth", str(tmp_path / "nope.amc"),
         "--out", str(tmp_path / "cap")],
        capture_output=True, text=True,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "nope.amc" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_every_verb_has_help() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "verb")
    for name, verb_parser in sub.choices.items():
        assert verb_parser.format_help(), name
