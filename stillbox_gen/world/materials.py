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
import copy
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
        return np.array(self.attribute_values(), np.float32)

    def attribute_values(self) -> list[float]:
        """:meth:`attributes` as 8 Python floats (a scene's rows are converted at once)."""
        return [*self.color, float(self.textured), self.f0, self.roughness, float(self.metal),
                float(self.reflection)]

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
    # every kind at once (a scalar searchsorted per primitive cost as much as the rest)
    codes = np.minimum(np.searchsorted(edges, u[:, 0], side="right"), len(MATERIAL_KINDS) - 1)
    out = []
    for k, row in zip(codes.tolist(), u.tolist(), strict=True):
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
    return dataclasses.replace(scene, primitives=tuple(
        _with_material(p, m) for p, m in zip(scene.primitives, materials, strict=True)))


def _with_material(p, m: Material):
    """``dataclasses.replace(p, material=m)`` without re-running the primitive's validation
    (its fields are already checked and frozen; a material is not validated there): a
    shallow copy with its own params dict, the read-only transform shared."""
    q = copy.copy(p)
    object.__setattr__(q, "params", {k: (list(v) if isinstance(v, list) else v)
                                     for k, v in p.params.items()})
    object.__setattr__(q, "material", m)
    return q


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
