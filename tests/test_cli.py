"""The ``volpose`` command line: help, usage errors and the exit-code contract."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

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


def test_usage_errors_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    for argv in (["no-such-verb"], ["carve"], ["describe", "cap", "--out", "d.npz", "--bins", "x"],
                 ["train", "cap", "--out", "m.npz", "--bogus"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "--help" in err, err


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    from importlib.metadata import version

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"volpose {version('volpose')}"


def _help_of(verb: str, flag: str) -> str:
    sub = next(a for a in build_parser()._actions if a.dest == "verb")
    return next(a.help for a in sub.choices[verb]._actions if flag in a.option_strings)


def test_help_states_the_settings_defaults() -> None:
    """The options default to the settings classes' defaults (one place); their help says
    which they are, and must follow when those change."""
    from carve.hull import CarvingParams
    from descriptor.cylindrical import DescriptorParams
    from tracker.params import TrackingParams, TrainingParams

    t, c, d = TrainingParams(), CarvingParams(), DescriptorParams()
    assert f"({t.latent_dim})" in _help_of("train", "--latent-dim")
    assert f"({t.evaluations})" in _help_of("train", "--evaluations")
    assert f"{t.optimiser} (default)" in _help_of("train", "--optimiser")
    assert f"default {t.augment};" in _help_of("train", "--augment")
    assert f"default {t.augment_stride})" in _help_of("train", "--augment-stride")
    assert f"default {t.seed})" in _help_of("train", "--seed")
    for verb in ("carve", "describe", "train"):
        assert f"default {c.voxel:g})" in _help_of(verb, "--voxel")
        assert f"default {c.max_missing};" in _help_of(verb, "--max-missing")
        assert f"default {c.min_views};" in _help_of(verb, "--min-views")
    for verb in ("describe", "train"):
        assert f"default {d.nz},{d.na},{d.nr})" in _help_of(verb, "--bins")
    assert f"default, {TrackingParams().n_particles})" in _help_of("track", "--particles")
    assert f"default, {TrackingParams().smooth_window})" in _help_of("track", "--smooth")
    # The deprecated name of --evaluations is accepted but not advertised.
    sub = next(a for a in build_parser()._actions if a.dest == "verb")
    assert "--iterations" not in sub.choices["train"].format_help()


# --- volpose bench: benchmarks/ is loaded only when the verb runs, from a source checkout ------

REPO = Path(__file__).resolve().parents[1]


def test_bench_help_from_the_checkout() -> None:
    proc = subprocess.run([sys.executable, "-m", "tracker.cli", "bench", "--help"], cwd=REPO,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "usage: volpose bench" in proc.stdout
    for part in ("--quick", "--out", "--seed", "SUITE", "accuracy", "ablations"):
        assert part in proc.stdout


def test_the_cli_does_not_import_benchmarks() -> None:
    code = ("import sys; from tracker.cli import build_parser, _parse; build_parser(); "
            "_parse(['carve', 'cap', '--out', 'v']); "
            "assert not any(m.split('.')[0] == 'benchmarks' for m in sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


_FAKE_BENCH = '''
from pathlib import Path


def add_arguments(p):
    p.add_argument("suites", nargs="*")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", type=Path, default=Path("volpose-bench"))


def run_from_args(args):
    print(f"fake bench ran: quick={args.quick} suites={args.suites}")
'''


def _layout(root: Path, *, benchmarks: bool) -> Path:
    """A tree like a source checkout (``tracker/cli.py`` and its checks, ``carve/files.py``
    and, with ``benchmarks``, ``benchmarks/bench.py``), with stubs for the rest of the
    package."""
    for pkg in ("tracker", "carve"):
        (root / pkg).mkdir(parents=True)
        (root / pkg / "__init__.py").write_text("")
    for name in ("cli.py", "_cli_checks.py"):
        shutil.copy(REPO / "tracker" / name, root / "tracker" / name)
    shutil.copy(REPO / "carve" / "files.py", root / "carve" / "files.py")
    (root / "tracker" / "runtime.py").write_text("def configure_cpu():\n    pass\n")
    if benchmarks:
        (root / "benchmarks").mkdir()
        (root / "benchmarks" / "__init__.py").write_text("")
        (root / "benchmarks" / "bench.py").write_text(_FAKE_BENCH)
    return root


def _run_outside(tree: Path, cwd: Path, *argv: str) -> subprocess.CompletedProcess:
    """``volpose argv`` with ``tracker`` imported from ``tree`` but ``tree`` not on sys.path (as
    an installed package sees it), no site-packages (-S), in the folder ``cwd``."""
    code = (
        "import importlib.util, os, sys\n"
        f"init = {str(tree / 'tracker' / '__init__.py')!r}\n"
        "spec = importlib.util.spec_from_file_location('tracker', init, "
        "submodule_search_locations=[os.path.dirname(init)])\n"
        "pkg = importlib.util.module_from_spec(spec); sys.modules['tracker'] = pkg\n"
        "spec.loader.exec_module(pkg)\n"
        "sys.path[:] = [p for p in sys.path if p not in ('', '.')]\n"
        "from tracker.cli import main\n"
        f"sys.exit(main({list(argv)!r}))\n"
    )
    return subprocess.run([sys.executable, "-S", "-c", code], cwd=cwd, capture_output=True,
                          text=True, env={"PATH": os.environ.get("PATH", "")})


def test_bench_without_benchmarks_is_a_one_line_error(tmp_path: Path) -> None:
    from tracker.cli import NO_BENCH

    tree, cwd = _layout(tmp_path / "installed", benchmarks=False), tmp_path / "work"
    cwd.mkdir()
    for argv in (["bench", "--quick"], ["bench", "--help"], ["bench", "accuracy", "--bogus"]):
        proc = _run_outside(tree, cwd, *argv)
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.strip() == f"volpose bench: error: {NO_BENCH}"
        assert proc.stdout == ""
    assert list(cwd.iterdir()) == []  # no volpose-bench folder


def test_bench_loads_benchmarks_from_the_source_checkout(tmp_path: Path) -> None:
    tree, cwd = _layout(tmp_path / "checkout", benchmarks=True), tmp_path / "work"
    cwd.mkdir()
    proc = _run_outside(tree, cwd, "bench", "accuracy", "--quick", "--out", "b")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "fake bench ran: quick=True suites=['accuracy']"
    proc = _run_outside(tree, cwd, "bench", "--help")
    assert proc.returncode == 0 and "usage: volpose bench" in proc.stdout and "--quick" in (
        proc.stdout)
