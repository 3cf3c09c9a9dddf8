"""carve/files.py: atomic writes and the output-path policy every verb shares."""

from __future__ import annotations

import os

import pytest

from carve.files import OutputPathError, atomic_output, atomic_text, check_output


def test_atomic_text_creates_parents_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "a" / "b" / "out.txt"
    atomic_text(path, "hello")
    assert path.read_text() == "hello"
    assert sorted(p.name for p in path.parent.iterdir()) == ["out.txt"]
    assert oct(path.stat().st_mode & 0o777) == oct(0o644)


def test_failed_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "out.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(path) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert path.read_text() == "old" and sorted(os.listdir(tmp_path)) == ["out.txt"]


def test_temporary_keeps_the_suffix(tmp_path):
    with atomic_output(tmp_path / "x.npz") as tmp:
        assert tmp.suffix == ".npz" and tmp.parent == tmp_path
        tmp.write_bytes(b"")


def test_check_output(tmp_path):
    assert check_output(tmp_path / "new" / "deeper" / "e.bvh", suffixes=(".bvh",)).name == "e.bvh"
    with pytest.raises(OutputPathError, match=r"--out .*must end in \.bvh or \.amc"):
        check_output(tmp_path / "e.txt", suffixes=(".bvh", ".amc"), what="--out")
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(OutputPathError, match="is a file, so the folder cannot be created"):
        check_output(blocker / "sub" / "e.bvh", what="--out")
    with pytest.raises(OutputPathError, match="is a folder"):
        check_output(tmp_path, what="--out")
    with pytest.raises(OutputPathError, match="is a file, not a folder"):
        check_output(blocker, what="--out", folder=True)
    assert check_output(tmp_path / "dir", folder=True).name == "dir"
    assert check_output(blocker, what="--out") == blocker  # an existing file is overwritten
    assert not (tmp_path / "new").exists()  # a check creates nothing


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_check_output_refuses_a_read_only_folder(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(OutputPathError, match="not writable"):
            check_output(ro / "e.bvh")
    finally:
        ro.chmod(0o700)
