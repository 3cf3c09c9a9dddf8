"""mocap/trc.py: TRC and C3D positions, each read back by an independent reader (a plain TRC
parser written here from the format's description; the c3d package's own Reader)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mocap.trc import read_c3d, read_trc, write_c3d, write_trc

NAMES = ["root", "lhumerus", "rfoot"]


def _positions(n=7, seed=0):
    rng = np.random.default_rng(seed)
    pos = rng.normal(scale=0.8, size=(n, len(NAMES), 3)) + [0.0, 0.0, 1.0]
    pos[3, 1] = np.nan  # a joint missing in one frame
    return pos


def _plain_trc(path):
    """The TRC layout by hand: 5 header lines, then Frame#, Time and X Y Z per marker (mm)."""
    rows = [r.split("\t") for r in path.read_text().splitlines()]
    assert rows[0][:3] == ["PathFileType", "4", "(X/Y/Z)"]
    header = dict(zip(rows[1], rows[2], strict=True))
    names = [c for c in rows[3][2:] if c]
    assert rows[4][2:5] == ["X1", "Y1", "Z1"]
    data = [r for r in rows[5:] if any(r)]
    frames = np.array([[float(c) if c else np.nan for c in r[2:]] for r in data])
    times = np.array([float(r[1]) for r in data])
    return header, names, frames.reshape(len(data), len(names), 3), times, [int(r[0]) for r in data]


def test_trc_by_an_independent_parser(tmp_path):
    pos = _positions()
    write_trc(tmp_path / "j.trc", NAMES, pos, fps=60.0)
    header, names, mm, times, numbers = _plain_trc(tmp_path / "j.trc")
    assert names == NAMES and header["Units"] == "mm" and float(header["DataRate"]) == 60.0
    assert int(header["NumFrames"]) == 7 and int(header["NumMarkers"]) == 3
    assert numbers == list(range(1, 8))
    np.testing.assert_allclose(times, np.arange(7) / 60.0, atol=1e-6)
    # Written with 6 decimals of a millimetre.
    np.testing.assert_allclose(mm, pos * 1000.0, atol=1e-6, equal_nan=True)
    got_names, got, fps = read_trc(tmp_path / "j.trc")
    assert got_names == NAMES and fps == 60.0
    np.testing.assert_allclose(got, pos, atol=1e-9, equal_nan=True)


def test_c3d_by_the_c3d_package(tmp_path):
    c3d = pytest.importorskip("c3d")
    pos = _positions()
    write_c3d(tmp_path / "j.c3d", NAMES, pos, fps=60.0)
    with open(tmp_path / "j.c3d", "rb") as fh, warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="No analog data found")  # positions only
        reader = c3d.Reader(fh)
        assert [str(n).strip() for n in reader.point_labels] == NAMES
        assert reader.point_rate == 60.0
        frames = [points.copy() for _, points, _ in reader.read_frames()]
    assert len(frames) == 7
    # float32 storage of millimetres: 2 ** -24 relative, a few 1e-4 mm at a metre or two.
    for i, points in enumerate(frames):
        ok = points[:, 3] >= 0
        assert list(ok) == list(np.all(np.isfinite(pos[i]), axis=1))
        np.testing.assert_allclose(points[ok, :3], pos[i][ok] * 1000.0, atol=1e-3)
    names, got, fps = read_c3d(tmp_path / "j.c3d")
    assert names == NAMES and fps == 60.0
    np.testing.assert_allclose(got, pos, atol=1e-6, equal_nan=True)


def test_bad_input(tmp_path):
    with pytest.raises(ValueError, match=r"positions must be \(n_frames, 3, 3\)"):
        write_trc(tmp_path / "x.trc", NAMES, np.zeros((2, 2, 3)), fps=30.0)
    with pytest.raises(ValueError, match="unique"):
        write_trc(tmp_path / "x.trc", ["a", "a", "b"], np.zeros((2, 3, 3)), fps=30.0)
    with pytest.raises(ValueError, match="fps"):
        write_trc(tmp_path / "x.trc", NAMES, np.zeros((2, 3, 3)), fps=0.0)
    assert not any(tmp_path.iterdir())
    (tmp_path / "bad.trc").write_text("hello\n")
    with pytest.raises(ValueError, match="bad.trc.*not a TRC file"):
        read_trc(tmp_path / "bad.trc")
