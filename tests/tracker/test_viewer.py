"""The 3D viewer (``tracker.viewer``, ``volpose view``): a recording written headless from a small
synthesised capture, read back with rerun's own reader (``rerun.chunk.RrdReader``).

The estimate is the capture's ground truth with one of the 40 evaluated channels turned by
10 degrees, so the joint-angle error the recording carries is known exactly: sqrt(10^2 / 40) deg
in every frame. Skipped when rerun-sdk (the ``viewer`` extra) is not installed, except the test
that its absence is a one-line error.
"""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest

import mocap
from carve.capture import open_capture
from carve.grid import surface_voxels
from carve.hull import CarvingParams
from carve.volumes import carve_capture, read_volume, volume_path
from studio.synth import synthesize
from tracker.cli import main

N_FRAMES = 5
VOXEL = 0.05  # coarse voxels: the carving tables of a small capture build in a second
TURN_DEG = 10.0
#: One channel of 40 off by 10 degrees: the per-frame RMS over the 40 evaluated channels.
EXPECTED_RMS_DEG = math.sqrt(TURN_DEG**2 / 40)
#: The estimate goes through an AMC file: 9 significant digits (mocap/asf.py).
AMC_ATOL_DEG = 1e-6


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    out = tmp_path_factory.mktemp("view") / "capture"
    synthesize(mocap.shipped("18_15.amc"), out, frames=(40, 40 + N_FRAMES), seed=0,
               progress=False, width=160, height=120)
    return out


@pytest.fixture(scope="module")
def estimate(capture):
    """The truth with ``lfemur.rx`` turned by 10 degrees, as an AMC with its ASF beside it."""
    truth = open_capture(capture).ground_truth()
    values = truth.values.copy()
    values[:, truth.skeleton.channel_index("lfemur.rx")] += TURN_DEG
    folder = capture.parent / "estimate"
    folder.mkdir()
    skeleton = truth.skeleton.replace(source=str(folder / "estimate.asf"))
    mocap.write_asf(skeleton, folder / "estimate.asf")
    mocap.write_amc(truth.replace(values=values, skeleton=skeleton), folder / "estimate.amc")
    return folder / "estimate.amc"


@pytest.fixture(scope="module")
def volumes(capture):
    out = capture.parent / "volumes"
    carve_capture(capture, out, carving=CarvingParams(voxel=VOXEL), progress=False)
    return out


def _rows(path) -> dict[str, dict[int, dict]]:
    """Per entity, per ``frame`` (-1: static), the logged components (rerun's reader)."""
    from rerun.chunk import RrdReader

    rows: dict[str, dict[int, dict]] = {}
    for chunk in RrdReader(str(path)).stream():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if ":" in n]  # Archetype:component columns
        frames = batch.column("frame").to_pylist() if "frame" in batch.schema.names else None
        columns = {n: batch.column(n).to_pylist() for n in names}
        for r in range(batch.num_rows):
            frame = -1 if frames is None else frames[r]
            logged = rows.setdefault(chunk.entity_path.lstrip("/"), {}).setdefault(frame, {})
            logged.update({n: columns[n][r] for n in names if columns[n][r] is not None})
    return rows


def test_a_recording_holds_cameras_silhouettes_hulls_skeletons_and_the_error(
        capture, estimate, volumes, tmp_path):
    pytest.importorskip("rerun")
    from tracker.viewer import recorded_entities, write_recording

    out = tmp_path / "view.rrd"
    summary = write_recording(capture, out, estimate=estimate, volumes=volumes, progress=False)
    assert out.stat().st_size > 0 and summary.out == out
    assert summary.skeletons == ("truth", "estimate") and summary.hull.startswith("volumes")
    assert summary.error_deg == pytest.approx(EXPECTED_RMS_DEG, abs=AMC_ATOL_DEG)
    rows = _rows(out)
    cams = open_capture(capture).cameras
    expected = {"world", "world/hull", "world/truth/bones", "world/truth/joints",
                "world/estimate/bones", "world/estimate/joints", "error/joint_angle_rms_deg",
                "error/mpjpe_mm"}
    expected |= {f"world/cameras/{c.name}" for c in cams}
    expected |= {f"world/cameras/{c.name}/silhouette" for c in cams}
    assert expected <= set(rows) and set(summary.entities) == expected
    assert set(recorded_entities(out)) >= expected
    frames = set(range(N_FRAMES))
    for entity in expected - {"world", "error/joint_angle_rms_deg", "error/mpjpe_mm"} - {
            f"world/cameras/{c.name}" for c in cams}:
        assert set(rows[entity]) == frames, entity

    for cam in cams:  # the pinhole is the camera's K and image size; the pose its centre
        static = rows[f"world/cameras/{cam.name}"][-1]
        np.testing.assert_allclose(np.ravel(static["Pinhole:image_from_camera"]),
                                   cam.K.T.ravel(), rtol=1e-6)  # column-major, float32
        assert static["Pinhole:resolution"] == [[cam.width, cam.height]]
        np.testing.assert_allclose(static["Transform3D:translation"][0], cam.center,
                                   atol=1e-5)
    kin = mocap.forward_kinematics(open_capture(capture).ground_truth())
    for i in range(N_FRAMES):
        grid = read_volume(volume_path(volumes, i))
        assert len(rows["world/hull"][i]["Boxes3D:centers"]) == len(surface_voxels(grid)) > 0
        np.testing.assert_allclose(rows["world/truth/joints"][i]["Points3D:positions"],
                                   kin.positions[i], atol=1e-5)  # float32 metres
        error = rows["error/joint_angle_rms_deg"][i]["Scalars:scalars"]
        assert error == pytest.approx([EXPECTED_RMS_DEG], abs=AMC_ATOL_DEG)
        assert rows["error/mpjpe_mm"][i]["Scalars:scalars"][0] > 1.0  # the leg moved


def test_hulls_carved_on_the_fly_are_the_volumes(capture, volumes, tmp_path):
    """Without --volumes the recording carves each frame, with the same tables as
    ``volpose carve``: the same surface voxels; no estimate, so no error series."""
    pytest.importorskip("rerun")
    from tracker.viewer import write_recording

    out = tmp_path / "carved.rrd"
    summary = write_recording(capture, out, frames=(1, 4), carving=CarvingParams(voxel=VOXEL),
                              progress=False)
    assert summary.hull == "carved" and summary.frames == (1, 4) and summary.error_deg is None
    rows = _rows(out)
    assert set(rows["world/hull"]) == {1, 2, 3}
    assert not any(e.startswith("error/") or e.startswith("world/estimate") for e in rows)
    for i in (1, 2, 3):
        grid = read_volume(volume_path(volumes, i))
        centres = np.asarray(rows["world/hull"][i]["Boxes3D:centers"])
        expected = grid.spec.indices_to_points(surface_voxels(grid))
        np.testing.assert_allclose(centres, expected, atol=1e-5)  # float32 metres


def test_view_verb_writes_a_recording(capture, estimate, tmp_path, capsys):
    pytest.importorskip("rerun")
    out = tmp_path / "deeper" / "v.rrd"
    code = main(["view", str(capture), "--estimate", str(estimate), "--frames", "2:4",
                 "--voxel", str(VOXEL), "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "recorded frames 2:4" in printed and "estimate skeleton" in printed
    rows = _rows(out)
    assert set(rows["world/estimate/bones"]) == {2, 3}


def test_view_estimate_of_another_length_is_refused(capture, tmp_path, capsys):
    pytest.importorskip("rerun")
    truth = open_capture(capture).ground_truth()
    mocap.write_bvh(truth.slice(0, 3), tmp_path / "short.bvh")
    code = main(["view", str(capture), "--estimate", str(tmp_path / "short.bvh"), "--out",
                 str(tmp_path / "v.rrd")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "--estimate" in err[0] and "3 frames" in err[0] and f"has {N_FRAMES}" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["short.bvh"]


def test_without_rerun_view_says_how_to_install_it(capture, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` raises ImportError
    code = main(["view", str(capture), "--out", str(tmp_path / "v.rrd")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith("volpose view: error:") and 'pip install "volpose[viewer]"' in err[0]
    assert list(tmp_path.iterdir()) == []


REFUSALS = {
    "out_suffix": (["view", "{capture}", "--out", "{tmp}/v.txt"], "--out", ".rrd"),
    "no_capture": (["view", "{tmp}/nowhere", "--out", "{tmp}/v.rrd"], "CAPTURE", "no such folder"),
    "estimate_suffix": (["view", "{capture}", "--estimate", "{capture}/calibration.json",
                         "--out", "{tmp}/v.rrd"], "--estimate", ".bvh or .amc"),
    "estimate_missing": (["view", "{capture}", "--estimate", "{tmp}/e.bvh", "--out",
                          "{tmp}/v.rrd"], "--estimate", "no such file", "volpose track"),
    "volumes_missing": (["view", "{capture}", "--volumes", "{tmp}/vols", "--out", "{tmp}/v.rrd"],
                        "--volumes", "no such folder"),
    "volumes_without_the_frames": (["view", "{capture}", "--volumes", "{empty}", "--out",
                                    "{tmp}/v.rrd"], "--volumes", "no hull for 5 of the 5 frames",
                                   "volpose carve"),
    "frames_out_of_range": (["view", "{capture}", "--frames", "3:9", "--out", "{tmp}/v.rrd"],
                            "--frames 3:9 is out of range", "0 <= A < B <= 5"),
    "voxel_zero": (["view", "{capture}", "--voxel", "0", "--out", "{tmp}/v.rrd"], "--voxel"),
    "spawn_without_a_display": (["view", "{capture}", "--spawn"], "--spawn", "no display",
                                "--out FILE.rrd"),
    "out_and_spawn": (["view", "{capture}", "--spawn", "--out", "{tmp}/v.rrd"],
                      "not allowed with argument"),
    "track_rerun_suffix": (["track", "{capture}/calibration.json", "{capture}", "--out",
                            "{tmp}/e.bvh", "--rerun", "{tmp}/r.txt"], "--rerun", ".rrd"),
}


@pytest.mark.parametrize("case", sorted(REFUSALS))
def test_a_bad_view_is_refused_before_any_work(case, capture, tmp_path, capsys, monkeypatch):
    """Exit code 2, one line naming the option, nothing created."""
    pytest.importorskip("rerun")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    (tmp_path / "empty").mkdir()
    argv, *needles = REFUSALS[case]
    args = [a.format(capture=capture, tmp=tmp_path, empty=tmp_path / "empty") for a in argv]
    try:
        code = main(args)
    except SystemExit as exc:  # usage errors, as argparse raises them
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"volpose {args[0]}: error: "), err
    for needle in needles:
        assert needle in err[0], (needle, err[0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]
