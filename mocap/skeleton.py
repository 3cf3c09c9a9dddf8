"""The in-memory skeleton and motion shared by the ASF/AMC and BVH readers and writers.

A :class:`Skeleton` is a tree of bones in the Acclaim sense. Bone ``b`` with parent ``p``
starts at ``end(p) + G_p @ (offset_b + t_b)`` and ends at ``start(b) + G_b @ vector_b`` where
``G_b = G_p @ C_b @ M_b @ C_b^-1`` is its global rotation, ``C_b`` the rotation of its ``axis``
and ``M_b`` the rotation of its channel values (rotation dofs composed in ``rotation_order``,
first letter applied first), ``t_b`` its translation channels. All of it is in the file's own
y-up frame and units; :func:`mocap.forward_kinematics` converts to the z-up world in metres.

* An ASF bone has ``offset = 0``, ``vector = direction * length`` and ``rotation_order`` = its
  ``dof`` order; the root's ``offset`` is its ``position`` and its ``axis`` its ``orientation``.
* A BVH joint becomes the bone that starts at the joint: ``C = I``, ``vector`` = the offset
  shared by all its children (or its End Site; zero for the root and when children disagree),
  ``offset`` = its BVH offset minus the parent's ``vector``.

A :class:`Motion` is a skeleton plus per-frame channel values ``(n_frames, n_channels)`` in the
file's units and degrees, in the order of :attr:`Skeleton.channels` (bones in skeleton order,
each bone's ``dofs`` in file order), and a frame rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "MocapFormatError",
    "Bone",
    "Skeleton",
    "Motion",
    "DOF_NAMES",
    "CMU_UNIT_METRES",
]

#: Channel kinds a bone may carry.
DOF_NAMES = ("tx", "ty", "tz", "rx", "ry", "rz")

#: Metres per CMU ASF length unit: ``:units length 0.45`` means 1/0.45 inch (2.54/100/0.45).
CMU_UNIT_METRES = 0.0254 / 0.45


class MocapFormatError(ValueError):
    """A mocap file (or a Motion built from one) is malformed; the message names file and fix."""


def _frozen_array(value, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{what} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} has non-finite entries; fix the skeleton")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, slots=True, eq=False)
class Bone:
    """One bone (see the module docstring for the kinematic convention).

    Parameters
    ----------
    name : str
    parent : int
        Index of the parent bone in the skeleton, -1 for the root.
    offset : (3,) float64
        Start of this bone relative to the end of its parent, parent's rest frame, file units.
    vector : (3,) float64
        Start-to-end vector at rest, file units (ASF: ``direction * length``).
    axis : (3,) float64
        Euler angles (degrees) of the bone's local frame ``C`` (ASF ``axis``; zeros for BVH).
    axis_order : str
        Application order of ``axis`` (``"xyz"``: x first).
    dofs : tuple of str
        Channel kinds in file order, from ``DOF_NAMES``.
    rotation_order : str
        Application order of the rotation dofs (ASF: dof order; BVH: channel list reversed).
    limits : tuple of (float, float)
        ASF ``limits``, one per dof (kept for writing ASF; not enforced).
    """

    name: str
    parent: int
    offset: np.ndarray
    vector: np.ndarray
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis_order: str = "xyz"
    dofs: tuple[str, ...] = ()
    rotation_order: str = ""
    limits: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        what = f"bone {self.name!r}"
        set_(self, "offset", _frozen_array(self.offset, (3,), f"{what} offset"))
        set_(self, "vector", _frozen_array(self.vector, (3,), f"{what} vector"))
        set_(self, "axis", _frozen_array(self.axis, (3,), f"{what} axis"))
        set_(self, "dofs", tuple(self.dofs))
        set_(self, "limits", tuple((float(lo), float(hi)) for lo, hi in self.limits))
        bad = [d for d in self.dofs if d not in DOF_NAMES]
        if bad or len(set(self.dofs)) != len(self.dofs):
            raise ValueError(
                f"{what}: dofs must be distinct names from {DOF_NAMES}, got {self.dofs}"
            )
        rot = {d[1] for d in self.dofs if d[0] == "r"}
        if sorted(self.rotation_order) != sorted(rot) or len(self.rotation_order) != len(rot):
            raise ValueError(
                f"{what}: rotation_order {self.rotation_order!r} must list its rotation dofs "
                f"{sorted(rot)} once each"
            )
        if sorted(self.axis_order) != ["x", "y", "z"]:
            raise ValueError(
                f"{what}: axis_order must be a permutation of 'xyz', got {self.axis_order!r}"
            )
        if self.limits and len(self.limits) != len(self.dofs):
            raise ValueError(f"{what}: {len(self.limits)} limits for {len(self.dofs)} dofs")

    @property
    def rotation_dofs(self) -> tuple[str, ...]:
        """The rotation dofs in application order (e.g. ``("rx", "ry", "rz")``)."""
        return tuple("r" + a for a in self.rotation_order)

    def replace(self, **changes) -> Bone:
        """A copy with some fields changed."""
        fields = {name: getattr(self, name) for name in Bone.__dataclass_fields__}
        unknown = set(changes) - set(fields)
        if unknown:
            raise TypeError(f"unknown Bone fields: {sorted(unknown)}")
        fields.update(changes)
        return Bone(**fields)


@dataclass(frozen=True, slots=True, eq=False)
class Skeleton:
    """A bone tree, root first, every parent before its children.

    Parameters
    ----------
    bones : tuple of Bone
    metres_per_unit : float
        File length unit in metres (CMU ASF: ``CMU_UNIT_METRES``; BVH centimetres: 0.01).
    name : str
        Skeleton name (ASF ``:name``; BVH: the file stem).
    source : str
        The file it was read from ("" if built in memory), used in error messages.
    """

    bones: tuple[Bone, ...]
    metres_per_unit: float
    name: str = "skeleton"
    source: str = ""
    _index: dict = field(init=False, repr=False)
    _channel_index: dict = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "bones", tuple(self.bones))
        where = self.source or self.name
        if not self.bones:
            raise ValueError(f"{where}: a skeleton needs at least a root bone")
        if self.bones[0].parent != -1:
            raise ValueError(f"{where}: the first bone must be the root (parent -1)")
        index: dict[str, int] = {}
        for i, bone in enumerate(self.bones):
            if bone.name in index:
                raise ValueError(f"{where}: bone name {bone.name!r} appears twice; rename one")
            if i and not 0 <= bone.parent < i:
                raise ValueError(
                    f"{where}: bone {bone.name!r} must come after its parent (parent index "
                    f"{bone.parent} at position {i})"
                )
            index[bone.name] = i
        if not (np.isfinite(self.metres_per_unit) and self.metres_per_unit > 0):
            raise ValueError(
                f"{where}: metres_per_unit must be positive, got {self.metres_per_unit}"
            )
        set_(self, "metres_per_unit", float(self.metres_per_unit))
        set_(self, "_index", index)
        set_(self, "_channel_index", {c: n for n, c in enumerate(self.channels)})

    def __repr__(self) -> str:
        return (f"Skeleton(name={self.name!r}, n_bones={self.n_bones}, "
                f"n_channels={self.n_channels}, metres_per_unit={self.metres_per_unit:.6g})")

    # -- structure ---------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """Bone names, root first."""
        return tuple(b.name for b in self.bones)

    @property
    def parents(self) -> tuple[int, ...]:
        """Parent index per bone (-1 for the root)."""
        return tuple(b.parent for b in self.bones)

    @property
    def n_bones(self) -> int:
        return len(self.bones)

    @property
    def root(self) -> Bone:
        return self.bones[0]

    def children(self, bone: int | str) -> tuple[int, ...]:
        """Indices of the direct children of ``bone`` (index or name)."""
        i = self.bone_index(bone) if isinstance(bone, str) else int(bone)
        return tuple(n for n, b in enumerate(self.bones) if b.parent == i)

    def bone_index(self, name: str) -> int:
        """Index of the bone called ``name`` (KeyError naming the skeleton when absent)."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(
                f"{self.source or self.name}: no bone named {name!r} "
                f"(bones: {', '.join(self.names)})"
            ) from None

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def bone(self, name: str) -> Bone:
        return self.bones[self.bone_index(name)]

    # -- channels ----------------------------------------------------------------------------
    @property
    def channels(self) -> tuple[str, ...]:
        """``"bone.dof"`` names, one per column of :attr:`Motion.values`."""
        return tuple(f"{b.name}.{d}" for b in self.bones for d in b.dofs)

    @property
    def n_channels(self) -> int:
        return sum(len(b.dofs) for b in self.bones)

    def channel_index(self, name: str) -> int:
        """Column of channel ``"bone.dof"`` in :attr:`Motion.values`."""
        try:
            return self._channel_index[name]
        except KeyError:
            raise KeyError(f"{self.source or self.name}: no channel named {name!r}") from None

    def channel_slice(self, bone: int | str) -> slice:
        """Columns of one bone's channels (its ``dofs`` order)."""
        i = self.bone_index(bone) if isinstance(bone, str) else int(bone)
        start = sum(len(b.dofs) for b in self.bones[:i])
        return slice(start, start + len(self.bones[i].dofs))

    def replace(self, **changes) -> Skeleton:
        """A copy with some fields changed."""
        fields = {"bones": self.bones, "metres_per_unit": self.metres_per_unit,
                  "name": self.name, "source": self.source}
        unknown = set(changes) - set(fields)
        if unknown:
            raise TypeError(f"unknown Skeleton fields: {sorted(unknown)}")
        fields.update(changes)
        return Skeleton(**fields)


@dataclass(frozen=True, slots=True, eq=False)
class Motion:
    """Per-frame channel values on a skeleton.

    Parameters
    ----------
    skeleton : Skeleton
    values : (n_frames, n_channels) float64
        Channel values in file units (translations) and degrees (rotations), columns in the
        order of ``skeleton.channels``.
    fps : float
        Frames per second.
    source : str
        The file it was read from ("" if built in memory), used in error messages.
    """

    skeleton: Skeleton
    values: np.ndarray
    fps: float
    source: str = ""

    def __post_init__(self) -> None:
        where = self.source or "motion"
        values = np.array(self.values, dtype=np.float64)
        if values.ndim != 2 or values.shape[1] != self.skeleton.n_channels:
            raise ValueError(
                f"{where}: values must have shape (n_frames, {self.skeleton.n_channels}) for this "
                f"skeleton, got {values.shape}"
            )
        if not np.all(np.isfinite(values)):
            frame = int(np.argwhere(~np.isfinite(values))[0, 0])
            raise ValueError(f"{where}: frame {frame} has non-finite channel values; fix the data")
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"{where}: fps must be positive, got {self.fps}")
        values.flags.writeable = False
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "fps", float(self.fps))

    def __repr__(self) -> str:
        return (f"Motion(skeleton={self.skeleton.name!r}, n_frames={self.n_frames}, "
                f"fps={self.fps:g}, source={self.source!r})")

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return max(self.n_frames - 1, 0) / self.fps

    def channel(self, name: str) -> np.ndarray:
        """``(n_frames,)`` values of channel ``"bone.dof"``."""
        return self.values[:, self.skeleton.channel_index(name)]

    def slice(self, start: int | None = None, stop: int | None = None,
              step: int | None = None) -> Motion:
        """Frames ``start:stop:step`` (Python slice semantics) as a new Motion.

        A ``step`` other than 1 divides the frame rate by ``step`` (every step-th frame)."""
        step = 1 if step is None else int(step)
        if step < 1:
            raise ValueError(f"{self.source or 'motion'}: slice step must be >= 1, got {step}")
        return self.replace(values=self.values[start:stop:step], fps=self.fps / step)

    def frames(self, start: int | None = None, stop: int | None = None) -> Motion:
        """Alias of :meth:`slice`."""
        return self.slice(start, stop)

    def replace(self, **changes) -> Motion:
        """A copy with some fields changed (values are re-validated)."""
        fields = {"skeleton": self.skeleton, "values": self.values, "fps": self.fps,
                  "source": self.source}
        unknown = set(changes) - set(fields)
        if unknown:
            raise TypeError(f"unknown Motion fields: {sorted(unknown)}")
        fields.update(changes)
        return Motion(**fields)
