"""The settings a model was trained with, as one typed record stored in the model file.

:class:`ModelSettings` aggregates the carving (:class:`carve.hull.CarvingParams`), descriptor
(:class:`descriptor.DescriptorParams`) and training (:class:`tracker.params.TrainingParams`)
settings; it owns none of them. Tracking a capture with a model carves and describes it exactly
as the training captures were, so these travel with the model: ``model.metadata["settings"]``
holds :meth:`ModelSettings.to_record`, and :func:`settings_of` reads it back. Model files
written before the record existed (their settings under ``metadata["descriptor"]``) still load.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from carve.hull import CarvingParams
from descriptor.cylindrical import DescriptorParams
from tracker.params import TrainingParams

__all__ = ["ModelSettings", "settings_of", "params_to_dict", "params_from_dict",
           "SETTINGS_VERSION"]

#: Version of the settings record; a newer one is refused with a clear message.
SETTINGS_VERSION = 1


def params_to_dict(params: Any) -> dict[str, Any]:
    """A settings dataclass as a JSON-ready dict (tuples become lists)."""
    out = {}
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def params_from_dict(cls: type, data: dict[str, Any], where: str) -> Any:
    """The settings dataclass ``cls`` from :func:`params_to_dict`'s dict.

    Unknown keys are refused (a record from a newer volpose); missing keys take ``cls``'s
    defaults; lists become tuples. ``where`` names the record in messages.
    """
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a mapping of settings, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{where}: unknown setting(s) {', '.join(unknown)} for "
                         f"{cls.__name__}; the file was written by a newer volpose, upgrade it")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
    try:
        return cls(**kw)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{where}: {err}") from err


@dataclass(frozen=True, slots=True)
class ModelSettings:
    """Carving, descriptor and training settings of one model (see the module docstring)."""

    carving: CarvingParams = field(default_factory=CarvingParams)
    descriptor: DescriptorParams = field(default_factory=DescriptorParams)
    training: TrainingParams = field(default_factory=TrainingParams)

    def __post_init__(self) -> None:
        for name, cls in (("carving", CarvingParams), ("descriptor", DescriptorParams),
                          ("training", TrainingParams)):
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"ModelSettings.{name} must be a {cls.__name__}, got "
                                f"{type(getattr(self, name)).__name__}")

    def to_record(self) -> dict[str, Any]:
        """The JSON record stored in ``model.metadata["settings"]``."""
        return {"version": SETTINGS_VERSION,
                "carving": params_to_dict(self.carving),
                "descriptor": params_to_dict(self.descriptor),
                "training": params_to_dict(self.training)}

    @classmethod
    def from_record(cls, record: dict[str, Any], where: str = "settings") -> ModelSettings:
        """Inverse of :meth:`to_record` (``where`` names the file in messages)."""
        version = record.get("version")
        if version != SETTINGS_VERSION:
            raise ValueError(f"{where}: settings record version {version!r}, this volpose reads "
                             f"version {SETTINGS_VERSION}; upgrade volpose or retrain the model")
        return cls(
            carving=params_from_dict(CarvingParams, record.get("carving", {}),
                                     f"{where} (carving)"),
            descriptor=params_from_dict(DescriptorParams, record.get("descriptor", {}),
                                        f"{where} (descriptor)"),
            training=params_from_dict(TrainingParams, record.get("training", {}),
                                      f"{where} (training)"))


def _legacy(metadata: dict[str, Any], latent_dim: int | None) -> ModelSettings:
    """Settings of a model file written before the typed record (version-1 metadata)."""
    meta = metadata.get("descriptor", {})
    dkw = {k: meta[k] for k in ("nz", "na", "nr", "r_max") if k in meta}
    if meta.get("radius_edges") is not None:
        dkw["radius_edges"] = tuple(meta["radius_edges"])
    ckw = {k: meta[k] for k in ("voxel", "max_missing") if k in meta}
    aug = metadata.get("training", {}).get("augment", {})
    tkw: dict[str, Any] = {}
    if latent_dim is not None:
        tkw["latent_dim"] = int(latent_dim)
    if "bodies_per_capture" in aug:
        tkw["augment"] = int(aug["bodies_per_capture"])
    if "frame_stride" in aug:
        tkw["augment_stride"] = int(aug["frame_stride"])
    return ModelSettings(CarvingParams(**ckw), DescriptorParams(**dkw), TrainingParams(**tkw))


def settings_of(model: Any) -> ModelSettings:
    """The :class:`ModelSettings` a :class:`gpdm_jax.model.Model` was trained with.

    Reads ``model.metadata["settings"]``; for model files that predate it, the carving and
    descriptor settings recorded under ``metadata["descriptor"]`` (defaults for the rest).
    """
    metadata = getattr(model, "metadata", {}) or {}
    where = str(getattr(model, "source", None) or "model")
    if "settings" in metadata:
        return ModelSettings.from_record(metadata["settings"], where)
    return _legacy(metadata, getattr(model, "latent_dim", None))
