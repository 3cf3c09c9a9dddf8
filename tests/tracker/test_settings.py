"""Typed settings (tracker/params.py, tracker/settings.py): defaults, checks on construction,
and the record stored in the model file, old model files included."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from carve.hull import CarvingParams
from descriptor.cylindrical import DescriptorParams
from tracker.params import TrackingParams, TrainingParams
from tracker.settings import ModelSettings, params_from_dict, params_to_dict, settings_of


@pytest.mark.parametrize(("cls", "kw", "field"), [
    (TrainingParams, {"latent_dim": 0}, "latent_dim"),
    (TrainingParams, {"evaluations": 0}, "evaluations"),
    (TrainingParams, {"evaluations": 2.5}, "evaluations"),
    (TrainingParams, {"optimiser": "adam"}, "optimiser"),
    (TrainingParams, {"augment": -1}, "augment"),
    (TrainingParams, {"augment_stride": 0}, "augment_stride"),
    (TrainingParams, {"seed": -2}, "seed"),
    (TrackingParams, {"n_particles": 0}, "n_particles"),
    (TrackingParams, {"n_psi": 0}, "n_psi"),
    (TrackingParams, {"psi_window": 4.0}, "psi_window"),
    (TrackingParams, {"switch_prob": 0.5}, "switch_prob"),
    (TrackingParams, {"back_mapping": "knn"}, "back_mapping"),
    (TrackingParams, {"side_rows": "nearest"}, "side_rows"),
    (TrackingParams, {"settle_by": "odd"}, "settle_by"),
    (TrackingParams, {"settle_switch_prob": 0.0}, "settle_switch_prob"),
    (TrackingParams, {"settle_temperature": 0.0}, "settle_temperature"),
    (TrackingParams, {"smooth_window": 6}, "smooth_window"),
    (TrackingParams, {"smooth_window": 2.0}, "smooth_window"),
    (TrackingParams, {"pose_samples": 0}, "pose_samples"),
    (TrackingParams, {"neighbour_pose_weight": 1.5}, "neighbour_pose_weight"),
    (TrackingParams, {"nu_scale": float("nan")}, "nu_scale"),
    (CarvingParams, {"voxel": 0}, "voxel"),
    (CarvingParams, {"voxel": -1}, "voxel"),
    (CarvingParams, {"max_missing": -3}, "max_missing"),
])
def test_bad_settings_are_refused_naming_the_field(cls, kw, field):
    with pytest.raises(ValueError, match=rf"{cls.__name__}: {field} must"):
        cls(**kw)


def test_settings_are_frozen_and_hashable():
    p = TrackingParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.n_particles = 3  # type: ignore[misc]
    assert hash(p) == hash(TrackingParams()) and p == TrackingParams()
    assert TrainingParams(latent_dim=np.int64(4)).latent_dim == 4  # numpy ints are whole


def test_psi_offsets():
    """Front and back: half of the candidates on each side, evenly over the window."""
    p = TrackingParams(n_psi=16, psi_window=0.5, front_back=True)
    off = np.asarray(p.psi_offsets())
    assert len(off) == 8 and off[0] == pytest.approx(-0.5) and off[-1] == pytest.approx(0.5)
    assert TrackingParams(n_psi=1, front_back=False).psi_offsets() == (0.0,)


def test_record_round_trip():
    s = ModelSettings(CarvingParams(voxel=0.03, max_missing=1), DescriptorParams(4, 12, 3),
                      TrainingParams(latent_dim=5, augment=0))
    record = s.to_record()
    assert record["version"] == 1 and record["carving"]["voxel"] == 0.03
    assert ModelSettings.from_record(record) == s
    # JSON turns tuples into lists; the record reads them back as tuples (hashable).
    assert ModelSettings.from_record(record).carving.capacity == CarvingParams().capacity


def test_record_refuses_unknown_or_newer_settings():
    record = ModelSettings().to_record()
    with pytest.raises(ValueError, match="unknown setting.*warp"):
        ModelSettings.from_record({**record, "carving": {**record["carving"], "warp": 1}})
    with pytest.raises(ValueError, match="version 2"):
        ModelSettings.from_record({**record, "version": 2})
    with pytest.raises(ValueError, match="voxel must"):
        ModelSettings.from_record({**record, "carving": {**record["carving"], "voxel": 0}})


def test_params_dict_helpers_round_trip():
    p = TrackingParams(n_particles=77, pose_samples=None)
    assert params_from_dict(TrackingParams, params_to_dict(p), "test") == p


class _Model:
    def __init__(self, metadata, latent_dim=6):
        self.metadata, self.latent_dim = metadata, latent_dim


def test_settings_of_reads_the_record_and_old_model_files():
    s = ModelSettings(CarvingParams(voxel=0.04), DescriptorParams(5, 8, 2),
                      TrainingParams(latent_dim=3))
    assert settings_of(_Model({"settings": s.to_record()})) == s
    # A model file written before the record: its settings under metadata["descriptor"].
    old = _Model({"descriptor": {"nz": 5, "na": 8, "nr": 2, "r_max": 0.5, "radius_edges": None,
                                 "voxel": 0.04, "max_missing": 1},
                  "training": {"augment": {"bodies_per_capture": 2, "frame_stride": 3}}},
                 latent_dim=3)
    got = settings_of(old)
    assert got.carving == CarvingParams(voxel=0.04, max_missing=1)
    assert got.descriptor == DescriptorParams(5, 8, 2)
    assert got.training == TrainingParams(latent_dim=3, augment=2, augment_stride=3)
    assert settings_of(_Model({})) == ModelSettings(training=TrainingParams(latent_dim=6))


def test_settings_survive_the_model_file(tmp_path):
    """The record travels through Model.save / load as it was written."""
    from gpdm_jax.model import Model, fit_model

    rng = np.random.default_rng(0)
    t = np.linspace(0, 4 * np.pi, 30)
    V = np.stack([np.sin(t + k) for k in range(10)], axis=1) + 0.01 * rng.normal(size=(30, 10))
    poses = np.stack([np.cos(t + 0.1 * k) for k in range(40)], axis=1)
    s = ModelSettings(CarvingParams(voxel=0.05), DescriptorParams(2, 5, 1),
                      TrainingParams(latent_dim=2, augment=0))
    model = fit_model([V], [poses], latent_dim=2, max_iters=20, gp_max_iters=20, seed=0,
                      metadata={"settings": s.to_record()}, progress=False)
    model.save(tmp_path / "m.npz")
    assert settings_of(Model.load(tmp_path / "m.npz")) == s
