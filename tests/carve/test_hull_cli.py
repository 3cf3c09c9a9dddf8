"""`volpose carve` and `volpose describe` on a tiny synthetic capture."""

from __future__ import annotations

import numpy as np
import pytest

from tests.reference.carve_ref import camera_ring, ellipsoid_silhouettes, sphere

BOX = "-0.5,-0.5,0,0.5,0.5,1.2"


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    from carve.calibration import Calibration
    from carve.capture import CaptureWriter

    cams = camera_ring(4, radius=2.5, heights=(1.8, 1.2), target=(0.0, 0.0, 0.6),
                       focal=160.0, width=160, height=120)
    out = tmp_path_factory.mktemp("cli") / "capture"
    frames = [ellipsoid_silhouettes(cams, [sphere((0.1 * i, 0.0, 0.6), 0.25)]) for i in (0, 1)]
    frames.append(np.zeros_like(frames[0]))  # nobody in the box
    with CaptureWriter(out, Calibration(cameras=cams)) as w:
        for i, f in enumerate(frames):
            w.write_frame(i, f)
    return out, cams, frames


def test_carve_writes_every_frame(capture, tmp_path):
    from carve.hull import CarvingParams, build_tables, carve
    from carve.volumes import read_volume
    from tracker.cli import main

    root, cams, frames = capture
    out, png = tmp_path / "volumes", tmp_path / "hull.png"
    assert main(["carve", str(root), "--out", str(out), "--voxel", "0.05", f"--box={BOX}",
                 "--preview", str(png)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["000000.npz", "000001.npz", "000002.npz"]
    tables = build_tables(cams, box=[float(v) for v in BOX.split(",")], voxel=0.05,
                          params=CarvingParams())
    for i, f in enumerate(frames):
        grid = read_volume(out / f"{i:06d}.npz")
        np.testing.assert_array_equal(grid.occupancy, carve(f, tables).occupancy)
        np.testing.assert_allclose(grid.grid_to_world, tables.spec.grid_to_world)
    assert read_volume(out / "000002.npz").is_empty
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_min_views_drops_the_voxels_few_cameras_see(tmp_path):
    """``--min-views``: with all-foreground silhouettes and a box wider than the cameras'
    common view, a voxel is occupied exactly when at least ``min_views`` cameras see it (the
    default 2, or ``--min-views 4``), by the carving's own pixel rule."""
    from carve.calibration import Calibration
    from carve.capture import CaptureWriter
    from carve.hull import CarvingParams, voxel_pixels
    from carve.volumes import read_volume
    from tracker.cli import main

    cams = camera_ring(4, radius=2.5, heights=(1.8, 1.2), target=(0.0, 0.0, 0.6),
                       focal=160.0, width=160, height=120)
    root = tmp_path / "capture"
    with CaptureWriter(root, Calibration(cameras=cams)) as w:
        w.write_frame(0, np.ones((4, 120, 160), bool))
    for given, min_views in ((None, CarvingParams().min_views), (4, 4)):
        out = tmp_path / f"v{given}"
        extra = [] if given is None else ["--min-views", str(given)]
        assert main(["carve", str(root), "--out", str(out), "--voxel", "0.1",
                     "--box=-2,-2,0,2,2,1.2", *extra]) == 0
        grid = read_volume(out / "000000.npz")
        index = np.indices(grid.occupancy.shape).reshape(3, -1).T
        centres = (np.c_[index, np.ones(len(index))] @ grid.grid_to_world.T)[:, :3]
        n_seen = sum(voxel_pixels(cam, centres)[2].astype(int) for cam in cams)
        assert np.any((n_seen >= 2) & (n_seen < 4))  # the box reaches past the common view
        np.testing.assert_array_equal(grid.occupancy.ravel(), n_seen >= min_views)


def test_carve_writes_meshes(capture, tmp_path):
    """``--mesh FOLDER``: each frame's hull as a mesh enclosing exactly its voxels."""
    import trimesh

    from carve.volumes import read_volume
    from tracker.cli import main

    root, _, _ = capture
    out, meshes = tmp_path / "volumes", tmp_path / "new" / "meshes"
    assert main(["carve", str(root), "--out", str(out), "--voxel", "0.05", f"--box={BOX}",
                 "--mesh", str(meshes), "--mesh-format", "glb"]) == 0
    assert sorted(p.name for p in meshes.iterdir()) == ["000000.glb", "000001.glb",
                                                       "000002.glb"]
    grid = read_volume(out / "000000.npz")
    mesh = trimesh.load(meshes / "000000.glb", force="mesh")
    # GLB vertices are float32: the volume to 1e-4 (tests/carve/test_mesh.py).
    assert mesh.volume == pytest.approx(grid.n_occupied * 0.05**3, rel=1e-4)


def test_describe_writes_the_sequence(capture, tmp_path):
    from descriptor.sequence import read_descriptors
    from tracker.cli import main

    root, _, _ = capture
    out = tmp_path / "d.npz"
    assert main(["describe", str(root), "--out", str(out), "--voxel", "0.05", f"--box={BOX}",
                 "--bins", "4,8,2"]) == 0
    d = read_descriptors(out)
    assert d["descriptors"].shape == (3, 64)
    assert d["empty"].tolist() == [False, False, True]
    assert np.all(np.isfinite(d["descriptors"]))
    np.testing.assert_allclose(d["descriptors"][:2].sum(axis=1), 1.0, rtol=1e-5)
    assert d["bins"].tolist() == [4, 8, 2]
    assert np.isnan(d["centroids"][2]).all() and np.isfinite(d["centroids"][:2]).all()


def test_bad_input_exits_2(capture, tmp_path, capsys):
    from tracker.cli import main

    root, _, _ = capture
    assert main(["carve", str(tmp_path / "nowhere"), "--out", str(tmp_path / "v")]) == 2
    assert "volpose carve: error:" in capsys.readouterr().err
    assert main(["carve", str(root), "--out", str(tmp_path / "v"), f"--box={BOX}",
                 "--max-missing", "9"]) == 2
    err = capsys.readouterr().err
    assert "max-missing" in err or "max_missing" in err
    assert main(["describe", str(root), "--out", str(tmp_path / "d.txt"), f"--box={BOX}"]) == 2
    assert not (tmp_path / "d.txt").exists()
