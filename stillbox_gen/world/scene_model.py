"""The scene model: a textured box, textured primitives and world-fixed lights (pure numpy).

World frame = camera frame of frame 0 (OpenCV: x right, y down, z forward), metres. The JSON
schema of :meth:`Scene.to_dict` is in docs/conventions.md ("Scene description"); sampling lives
in :mod:`stillbox_gen.world.scene`, mesh building in :mod:`stillbox_gen.world.meshes`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from .geometry import invert_transform
from .materials import Material, MaterialError
from .primitives import KINDS, bounding_radius, exact_clearance, kind_names

WALL_FACES = ("-x", "+x", "-y", "+y", "-z", "+z")  # order of Box.textures (box frame)


class SceneError(ValueError):
    """A scene cannot satisfy its constraints (or a scene dict is malformed). One line."""


def _frozen(a: Any, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)  # a copy: the caller's array stays theirs
    if arr.shape != shape or not np.isfinite(arr).all():
        raise SceneError(f"{name} must be a finite {shape} array, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


def plain_params(params: dict[str, Any]) -> dict[str, Any]:
    """``Primitive.params`` as stored: each value a float, or a list of floats (a new dict)."""
    return {k: (v if type(v) is float
                else float(v) if isinstance(v, float) or np.ndim(v) == 0
                else [float(x) for x in v]) for k, v in params.items()}


@dataclass(frozen=True, eq=False)
class Box:
    """The textured room. extents: ``(3,) float64`` full side lengths (m, box frame);
    T_world_box: ``(4, 4) float64`` box centre and orientation; textures: 6 ids for the faces
    -x, +x, -y, +y, -z, +z (box frame; walls face inward); texture_scale: metres per repeat."""

    extents: np.ndarray
    T_world_box: np.ndarray
    textures: tuple[str, ...]
    texture_scale: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "extents", _frozen(self.extents, (3,), "box.extents"))
        T = _frozen(self.T_world_box, (4, 4), "box.T_world_box")
        object.__setattr__(self, "T_world_box", T)
        object.__setattr__(self, "textures", tuple(str(t) for t in self.textures))
        object.__setattr__(self, "texture_scale", float(self.texture_scale))
        if len(self.textures) != 6:
            raise SceneError(f"box needs 6 wall textures, got {len(self.textures)}")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Box):
            return NotImplemented
        return (np.array_equal(self.extents, other.extents)
                and np.array_equal(self.T_world_box, other.T_world_box)
                and self.textures == other.textures and self.texture_scale == other.texture_scale)

    __hash__ = None  # type: ignore[assignment]  # mutable-looking arrays: not hashable

    def to_dict(self) -> dict[str, Any]:
        return {"extents": self.extents.tolist(), "T_world_box": self.T_world_box.tolist(),
                "textures": list(self.textures), "texture_scale": self.texture_scale}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Box:
        return Box(d["extents"], d["T_world_box"], tuple(d["textures"]), d["texture_scale"])


@dataclass(frozen=True, eq=False)
class Primitive:
    """One textured object, centred at its object-frame origin (cone/cylinder axis +z spanning
    ``[-h/2, h/2]``, apex at +h/2; torus in the object xy-plane). params: the keys of its
    kind's record (``world.primitives.KINDS[kind].params``; metres; cube ``extents`` is a
    3-list); segments: tessellation (cube: ``()``);
    T_world_obj: ``(4, 4) float64``; texture: texture id; material:
    :class:`stillbox_gen.world.materials.Material`, None in scenes before format 4 (matte)."""

    kind: str
    params: dict[str, Any]
    segments: tuple[int, ...]
    T_world_obj: np.ndarray
    texture: str
    material: Material | None = None

    def __post_init__(self) -> None:
        rec = KINDS.get(self.kind)
        if rec is None:
            raise SceneError(f"unknown primitive kind {self.kind!r}: choose from {kind_names()}")
        if set(self.params) != set(rec.params):
            raise SceneError(f"{self.kind} params must be {rec.params}, "
                             f"got {sorted(self.params)}")
        object.__setattr__(self, "params", plain_params(self.params))
        object.__setattr__(self, "segments", tuple(int(s) for s in self.segments))
        object.__setattr__(self, "T_world_obj", _frozen(self.T_world_obj, (4, 4), "T_world_obj"))
        object.__setattr__(self, "texture", str(self.texture))

    @classmethod
    def trusted(cls, kind: str, params: dict[str, Any], segments: tuple[int, ...],
                T_world_obj: np.ndarray, texture: str, material: Material | None = None
                ) -> Primitive:
        """A primitive from fields already in the form ``__post_init__`` gives them (a
        registered kind; :func:`plain_params` with the record's keys; a tuple of ints; a
        read-only finite ``(4, 4) float64`` array, kept as is, not copied; a str), unchecked:
        the scene sampler's path, where checking and copying cost more than the sampling."""
        p = object.__new__(cls)
        p.__dict__.update(kind=kind, params=params, segments=segments, T_world_obj=T_world_obj,
                          texture=texture, material=material)
        return p

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Primitive):
            return NotImplemented
        return (self.kind == other.kind and self.params == other.params
                and self.segments == other.segments and self.texture == other.texture
                and self.material == other.material
                and np.array_equal(self.T_world_obj, other.T_world_obj))

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        d = {"kind": self.kind, "params": {k: (list(v) if isinstance(v, list) else v)
                                           for k, v in self.params.items()},
             "segments": list(self.segments), "T_world_obj": self.T_world_obj.tolist(),
             "texture": self.texture}
        if self.material is not None:  # format 4 on; absent = matte, as before
            d["material"] = self.material.to_dict()
        return d

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Primitive:
        m = d.get("material")
        try:
            material = None if m is None else Material.from_dict(m)
        except MaterialError as e:
            raise SceneError(str(e)) from None
        return Primitive(d["kind"], dict(d["params"]), tuple(d["segments"]), d["T_world_obj"],
                         d["texture"], material)


@dataclass(frozen=True, eq=False)
class Light:
    """A directional light fixed in the world. direction: ``(3,) float64`` unit vector pointing
    from the surfaces TOWARDS the light (world frame); intensity: its share of the direct light
    (a scene's intensities sum to 1). Lambertian shading by world-fixed lights depends on the
    surface point only, never on the camera, so brightness constancy holds across views."""

    direction: np.ndarray
    intensity: float

    def __post_init__(self) -> None:
        d = _frozen(self.direction, (3,), "light.direction")
        n = float(np.linalg.norm(d))
        if not abs(n - 1.0) < 1e-6:
            raise SceneError(f"light.direction must be a unit vector, got norm {n:.6g}")
        object.__setattr__(self, "direction", d)
        w = float(self.intensity)
        if not (math.isfinite(w) and w >= 0.0):
            raise SceneError(f"light.intensity must be finite and >= 0, got {self.intensity!r}")
        object.__setattr__(self, "intensity", w)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Light):
            return NotImplemented
        return (np.array_equal(self.direction, other.direction)
                and self.intensity == other.intensity)

    __hash__ = None  # type: ignore[assignment]

    def to_dict(self) -> dict[str, Any]:
        return {"direction": self.direction.tolist(), "intensity": self.intensity}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Light:
        return Light(d["direction"], d["intensity"])


@dataclass(frozen=True)
class Scene:
    """A box, its primitives and world-fixed lights; world frame (= camera frame of frame 0),
    metres. ``lights`` may be empty (scenes of format version 1 have none): lit rendering then
    shows the unlit texture colour."""

    box: Box
    primitives: tuple[Primitive, ...]
    lights: tuple[Light, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict in the schema of docs/conventions.md (plain lists and floats)."""
        return {"box": self.box.to_dict(), "primitives": [p.to_dict() for p in self.primitives],
                "lights": [light.to_dict() for light in self.lights]}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Scene:
        """Inverse of :meth:`to_dict` (exact). Raises SceneError on a malformed dict."""
        try:
            return Scene(Box.from_dict(d["box"]),
                         tuple(Primitive.from_dict(p) for p in d["primitives"]),
                         tuple(Light.from_dict(x) for x in d.get("lights", ())))
        except SceneError:
            raise
        except (KeyError, TypeError, ValueError) as e:
            raise SceneError(f"malformed scene dict: {type(e).__name__}: {e}") from None


def _segment_distance(p: np.ndarray, path_end: np.ndarray) -> np.ndarray:
    """Distance of points ``(..., 3)`` to the segment origin -> path_end ``(3,)``."""
    L2 = float(path_end @ path_end)
    t = np.clip(p @ path_end / L2, 0.0, 1.0) if L2 > 0 else np.zeros(p.shape[:-1])
    return np.linalg.norm(p - t[..., None] * path_end, axis=-1)


# ----------------------------------------------------------------------------- checks


def min_clearance(scene: Scene, path_end: np.ndarray) -> float:
    """Smallest distance (m) between the camera path ``origin -> path_end`` and any surface:
    walls and spheres exact, kinds with a ``PrimitiveKind.clearance`` exact (cubes: segment to
    oriented box), the other kinds a lower bound (their bounding sphere). Negative when the
    path leaves the box or enters a sphere."""
    path_end = np.asarray(path_end, dtype=np.float64).reshape(3)
    ends = np.stack([np.zeros(3), path_end])
    T_box_world = invert_transform(scene.box.T_world_box)
    q = ends @ T_box_world[:3, :3].T + T_box_world[:3, 3]
    # Inside a box the nearest wall is a face plane; the distance is concave along the path.
    best = float(np.min(0.5 * scene.box.extents - np.abs(q)))
    exact, others = exact_clearance(list(scene.primitives), path_end)
    if others:
        centres = np.array([p.T_world_obj[:3, 3] for p in others])
        radii = np.array([bounding_radius(p) for p in others])  # exact for spheres
        best = min(best, float(np.min(_segment_distance(centres, path_end) - radii)))
    if len(exact):
        best = min(best, float(np.min(exact)))
    return best
