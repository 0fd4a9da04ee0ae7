"""Per-primitive materials: drawn per scene, stored in the scene description, turned into the
per-vertex attributes and per-scene uniforms the renderer's material shader reads (pure numpy).

Sampling (:func:`sample_materials`) uses its own random stream (``seeding.SceneRngs.material``)
and a fixed number of draws per primitive (:data:`DRAWS_PER_PRIMITIVE`) whatever its kind, so
the materials never change a geometry, texture or motion draw, and a primitive's material does
not depend on the others'. The model and its parameters: :mod:`stillbox_gen.core.material_config`
and docs/scenes.md ("Materials and the look").

Material attributes (:data:`ATTRIBUTES`, ``(8,) float32`` per run of faces, a uniform of the
shader): base colour r, g, b
(linear multipliers in [0, 1]), texture weight (1 = base x texture, 0 = base alone), F0
(dielectric Fresnel reflectance at normal incidence; metals take the base colour as F0),
roughness (GGX alpha), metalness (0 or 1), reflection weight (1 = mirror the scene's cube
map, 0 = not).
"""

from __future__ import annotations

import colorsys
import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core.material_config import MATERIAL_KINDS, MaterialConfig

DRAWS_PER_PRIMITIVE = 8  # kind, textured?, hue, saturation, value, roughness, F0, spare
ATTRIBUTES = ("r", "g", "b", "texture", "f0", "roughness", "metalness", "reflection")
MATTE = "matte"  # the kind every primitive has in materials.mode "matte" (format 3's look)
#: walls: diffuse photographs (not stored per scene: every wall has it)
WALL_ATTRIBUTES = np.array([1.0, 1.0, 1.0, 1.0, 0.0, 1.0, 0.0, 0.0], np.float32)


class MaterialError(ValueError):
    """A material dict is malformed. One line."""


@dataclass(frozen=True)
class Material:
    """One primitive's material. kind: ``"textured" | "plain" | "glossy" | "mirror"`` or
    ``"matte"``; color: base colour ``(r, g, b)`` in [0, 1] (white for a photo alone); textured:
    the base colour multiplies the primitive's texture (else it is a plain colour); roughness:
    GGX alpha; f0: Fresnel reflectance at normal incidence (a metal's F0 is its colour);
    metal: a metal (no diffuse part); reflection: mirrors the scene's cube map."""

    kind: str
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    textured: bool = True
    roughness: float = 1.0
    f0: float = 0.0
    metal: bool = False
    reflection: bool = False

    def attributes(self) -> np.ndarray:
        """The 8 per-vertex values of :data:`ATTRIBUTES`, ``(8,) float32``."""
        return np.array([*self.color, float(self.textured), self.f0, self.roughness,
                         float(self.metal), float(self.reflection)], np.float32)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "color": list(self.color), "textured": self.textured,
                "roughness": self.roughness, "f0": self.f0, "metal": self.metal,
                "reflection": self.reflection}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> Material:
        try:
            m = Material(str(d["kind"]), tuple(float(c) for c in d["color"]),
                         bool(d["textured"]), float(d["roughness"]), float(d["f0"]),
                         bool(d["metal"]), bool(d["reflection"]))
        except (KeyError, TypeError, ValueError) as e:
            raise MaterialError(f"malformed material {d!r}: {type(e).__name__}: {e}") from None
        if m.kind not in MATERIAL_KINDS + (MATTE,) or len(m.color) != 3:
            raise MaterialError(f"malformed material {d!r}")
        return m


def _between(r: tuple[float, float], u: float) -> float:
    return float(r[0] + (r[1] - r[0]) * u)


def sample_materials(rng: np.random.Generator, cfg: MaterialConfig, n: int
                     ) -> tuple[Material, ...]:
    """``n`` materials from ``rng`` (:data:`DRAWS_PER_PRIMITIVE` uniforms each, drawn at once;
    none in mode "matte", where every primitive is :data:`MATTE`)."""
    if cfg.mode == "matte":
        return tuple(Material(MATTE) for _ in range(n))
    u = rng.uniform(size=(n, DRAWS_PER_PRIMITIVE))
    edges = np.cumsum(cfg.kind_shares)
    out = []
    for row in u.tolist():
        k = min(int(np.searchsorted(edges, row[0], side="right")), len(MATERIAL_KINDS) - 1)
        kind = MATERIAL_KINDS[k]
        hue = row[2]
        if kind == "textured":
            out.append(Material(kind))
        elif kind == "plain":
            rgb = colorsys.hsv_to_rgb(hue, _between(cfg.plain_saturation_range, row[3]),
                                      _between(cfg.plain_value_range, row[4]))
            out.append(Material(kind, tuple(rgb), textured=False))
        elif kind == "glossy":
            textured = row[1] < cfg.glossy_textured_share
            rgb = (1.0, 1.0, 1.0) if textured else colorsys.hsv_to_rgb(
                hue, _between(cfg.plain_saturation_range, row[3]),
                _between(cfg.plain_value_range, row[4]))
            out.append(Material(kind, tuple(rgb), textured,
                                _between(cfg.glossy_roughness_range, row[5]),
                                _between(cfg.glossy_f0_range, row[6]), reflection=True))
        else:  # mirror: a metal whose colour is its F0 (chrome when unsaturated)
            rgb = colorsys.hsv_to_rgb(hue, _between(cfg.mirror_saturation_range, row[3]),
                                      _between(cfg.mirror_f0_range, row[6]))
            out.append(Material(kind, tuple(rgb), False,
                                _between(cfg.mirror_roughness_range, row[5]), 1.0, metal=True,
                                reflection=True))
    return tuple(out)


def with_materials(scene, materials: tuple[Material, ...]):
    """``scene`` with primitive i given ``materials[i]`` (a new Scene; the rest shared)."""
    if len(materials) != len(scene.primitives):
        raise MaterialError(f"{len(materials)} materials for {len(scene.primitives)} primitives")
    prims = tuple(dataclasses.replace(p, material=m)
                  for p, m in zip(scene.primitives, materials, strict=True))
    return dataclasses.replace(scene, primitives=prims)


# ----------------------------------------------------------------------------- render side


@dataclass(frozen=True, eq=False)
class SceneShading:
    """Per-scene uniforms of the material shader. light_dirs ``(K, 3) float32`` unit, towards
    the lights, world frame; light_shares ``(K,) float32`` (sum 1); ambient, exposure (see
    :class:`MaterialConfig`); env_origin ``(3,) float64`` world point the cube map is rendered
    from (metres); env_size: cube face side (px), 0 = no cube map (nothing reflects)."""

    light_dirs: np.ndarray
    light_shares: np.ndarray
    ambient: float
    exposure: float
    env_origin: np.ndarray
    env_size: int


class ShadedMeshes(dict):
    """The ``texture id -> MeshData`` of :func:`meshes.scene_meshes` (the same objects) plus
    what selects and feeds the material shader in the renderer:

    - ``.shading``: the scene's :class:`SceneShading`;
    - ``.ranges``: ``texture id -> [(first face, face count, (8,) float32 material, draw
      order)]``, the runs of faces of one material in that mesh (one per primitive, walls
      merged), each drawn with its material as a uniform, in ascending draw order (objects
      by distance from ``env_origin``, walls last);
    - ``.environment``: ``[(texture id, MeshData)]`` the cube map is rendered from (the six
      walls, each of the walls' material), or None = the scene itself.

    A renderer that ignores them draws the same geometry (the fake and stock pyrender do)."""

    shading: SceneShading
    ranges: dict
    environment: list | None = None


_WALL_ORDER = float("inf")
_COUNTS: dict[tuple, int] = {}  # (kind, segments) -> faces: the size does not matter


def _face_count(p) -> int:
    key = (p.kind, tuple(p.segments))
    if key not in _COUNTS:
        from .primitives import primitive_mesh

        _COUNTS[key] = primitive_mesh(p.kind, p.params, p.segments).num_faces
    return _COUNTS[key]


def shaded_meshes(scene, meshes: dict, cfg: MaterialConfig, env_origin) -> ShadedMeshes:
    """:func:`meshes.scene_meshes` output ``meshes`` with the material runs of each mesh (face
    order of scene_meshes: groups by texture id in first-use order, walls -x .. +z then
    primitives, members in order) and the scene's :class:`SceneShading`; ``env_origin``:
    ``(3,)`` world point (m) the cube map is seen from."""
    box = scene.box
    keys = [str(t) for t in box.textures] + [str(p.texture) for p in scene.primitives]
    rows = [WALL_ATTRIBUTES] * 6 + [
        (p.material or Material("textured")).attributes() for p in scene.primitives]
    faces = [2] * 6 + [_face_count(p) for p in scene.primitives]
    # Draw order: objects nearest the path's middle first, walls last, so that the depth test
    # rejects hidden fragments before they are shaded (the pixels do not depend on it).
    mid = np.asarray(env_origin, np.float64).reshape(3)
    order = [float(np.linalg.norm(p.T_world_obj[:3, 3] - mid)) for p in scene.primitives]
    groups: dict[str, list[int]] = {}
    for i, key in enumerate(keys):
        groups.setdefault(key, []).append(i)
    out = ShadedMeshes(meshes)
    out.ranges = {}
    for key, members in groups.items():
        runs: list[tuple[int, int, np.ndarray, float]] = []
        f0 = 0
        for i in members:
            if runs and i < 6 and runs[-1][3] == _WALL_ORDER:  # walls sharing a photo
                runs[-1] = (runs[-1][0], runs[-1][1] + faces[i], runs[-1][2], _WALL_ORDER)
            else:
                runs.append((f0, faces[i], rows[i], _WALL_ORDER if i < 6 else order[i - 6]))
            f0 += faces[i]
        if f0 != meshes[key].num_faces:
            raise MaterialError(f"texture group {key!r}: {f0} faces in the material runs, "
                                f"{meshes[key].num_faces} in the mesh")
        out.ranges[key] = runs
    lights = getattr(scene, "lights", ())
    if not cfg.environment_objects:
        from .lighting import direct_light
        from .meshes import box_meshes

        out.environment = [
            (key, dataclasses.replace(m, light=direct_light(m.normals, lights)))
            for key, m in box_meshes(box.extents, box.T_world_box, box.textures,
                                     box.texture_scale)]
    reflects = any(p.material is not None and p.material.reflection for p in scene.primitives)
    out.shading = SceneShading(
        np.array([lt.direction for lt in lights], np.float32).reshape(-1, 3),
        np.array([lt.intensity for lt in lights], np.float32),
        float(cfg.ambient), float(cfg.exposure), np.asarray(env_origin, np.float64).reshape(3),
        int(cfg.environment_size) if reflects else 0)
    return out
