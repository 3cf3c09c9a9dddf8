"""carve.preview: a PNG of a hull, drawn without touching matplotlib's global state."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from carve.grid import GridSpec, VoxelGrid

PNG = b"\x89PNG\r\n\x1a\n"


def _grid() -> VoxelGrid:
    occ = np.zeros((9, 9, 10), dtype=bool)
    occ[2:7, 2:7, 1:9] = True
    spec = GridSpec.from_box((0, 0, 0, 0.18, 0.18, 0.2), voxel=0.02)
    return VoxelGrid(occ, spec.grid_to_world, 0.02)


def test_writes_a_png_and_leaves_nothing_else(tmp_path):
    from carve.preview import write_preview

    path = write_preview(_grid(), tmp_path / "hull.png")
    assert path.read_bytes()[:8] == PNG
    assert [p.name for p in tmp_path.iterdir()] == ["hull.png"]


def test_empty_grid_and_given_colours(tmp_path):
    from carve.grid import surface_voxels
    from carve.preview import write_preview

    grid = _grid()
    empty = VoxelGrid(np.zeros_like(grid.occupancy), grid.grid_to_world, grid.voxel)
    assert write_preview(empty, tmp_path / "e.png").read_bytes()[:8] == PNG
    n = len(surface_voxels(grid))
    red = np.tile([1.0, 0.0, 0.0], (n, 1))
    assert write_preview(grid, tmp_path / "r.png", colours=red, legend="red").is_file()
    with pytest.raises(ValueError, match="colours must be"):
        write_preview(grid, tmp_path / "bad.png", colours=red[:-1])
    assert not (tmp_path / "bad.png").exists()


def test_bad_paths(tmp_path):
    from carve.preview import write_preview

    with pytest.raises(ValueError, match=r"\.png"):
        write_preview(_grid(), tmp_path / "hull.jpg")
    with pytest.raises(FileNotFoundError, match="create it"):
        write_preview(_grid(), tmp_path / "missing" / "hull.png")


def test_descriptor_colours(tmp_path):
    from carve.grid import surface_voxels
    from descriptor.cylindrical import bin_colours, write_bin_preview

    grid = _grid()
    colours, legend = bin_colours(grid)
    assert colours.shape == (len(surface_voxels(grid)), 3) and "azimuth" in legend
    assert np.all((colours >= 0) & (colours <= 1))
    assert write_bin_preview(grid, tmp_path / "bins.png").read_bytes()[:8] == PNG


def test_backend_is_left_alone(tmp_path):
    """Importing and calling the previews changes neither the backend nor pyplot's state."""
    script = textwrap.dedent(f"""
        import matplotlib
        matplotlib.use("svg")  # anything but Agg: a switch to Agg would show
        before = matplotlib.get_backend()
        import numpy as np
        import carve.preview, descriptor.cylindrical, studio.preview
        from carve.grid import GridSpec, VoxelGrid
        occ = np.zeros((6, 6, 6), bool); occ[1:5, 1:5, 1:5] = True
        spec = GridSpec.from_box((0, 0, 0, 0.12, 0.12, 0.12), voxel=0.02)
        grid = VoxelGrid(occ, spec.grid_to_world, 0.02)
        carve.preview.write_preview(grid, {str(tmp_path / "a.png")!r})
        descriptor.cylindrical.write_bin_preview(grid, {str(tmp_path / "b.png")!r})
        studio.preview.write_preview({str(tmp_path / "c.png")!r}, occ[:2], ["x", "y"])
        import sys
        assert matplotlib.get_backend() == before, (before, matplotlib.get_backend())
        assert "matplotlib.pyplot" not in sys.modules, "pyplot was imported"
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env={"JAX_PLATFORMS": "cpu", **os.environ})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("ok")
    for name in ("a.png", "b.png", "c.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG


def test_backend_unchanged_in_process(tmp_path):
    import matplotlib

    from carve.preview import write_preview

    before = matplotlib.get_backend()
    write_preview(_grid(), tmp_path / "hull.png")
    assert matplotlib.get_backend() == before
