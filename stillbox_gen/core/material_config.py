"""Typed material configuration (``GeneratorConfig.materials``): what the objects are made of
and how the scene is exposed (docs/scenes.md, "Materials and the look").

Two modes:

- ``"original"`` (default): the original Still Box's look. Each primitive draws one material
  kind with the shares of ``kind_shares``: ``textured`` (a photo, diffuse), ``plain`` (a plain
  colour, diffuse), ``glossy`` (a diffuse base, a photo or a plain colour, under a GGX specular
  lobe and a Fresnel reflection of the box) or ``mirror`` (a metal: GGX with a tinted Fresnel
  F0 and the box mirrored from a per-scene cube map). Walls are diffuse photographs; procedural
  textures are used only with ``procedural_textures``. Shading per fragment:
  ``exposure * (diffuse + specular + reflection)``, clamped to [0, 1], with the world-fixed
  lights of the scene (their ``light_intensities`` shares of a directional irradiance that
  makes a white surface facing every light ``1 - ambient``) plus the ``ambient`` sky.
- ``"matte"``: format 3's look, unchanged (Lambertian, per-vertex light, ``render.ambient``,
  objects textured from a palette of photos and procedural textures). Brightness constancy
  holds exactly; for experiments that need it.

Ranges are ``(lo, hi)``, drawn uniformly per primitive. Roughness is GGX's alpha (0 = perfect
mirror); F0 is the Fresnel reflectance at normal incidence (dielectrics ~0.02-0.08, metals
0.5-1); colours are drawn in HSV (hue uniform).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MATERIAL_MODES = ("original", "matte")
MATERIAL_KINDS = ("textured", "plain", "glossy", "mirror")


@dataclass(frozen=True)
class MaterialConfig:
    """Per-primitive materials and the exposure of ``mode="original"`` (module docstring)."""

    mode: str = "original"
    # Shares of (textured, plain, glossy, mirror) among the primitives; they sum to 1.
    kind_shares: tuple[float, float, float, float] = (0.3, 0.2, 0.3, 0.2)
    # Objects and walls may draw procedural textures (format 3 did, the original did not).
    procedural_textures: bool = False
    glossy_textured_share: float = 0.5  # glossy objects with a photo base (else plain colour)
    glossy_roughness_range: tuple[float, float] = (0.1, 0.35)
    glossy_f0_range: tuple[float, float] = (0.04, 0.08)
    mirror_roughness_range: tuple[float, float] = (0.02, 0.12)
    mirror_f0_range: tuple[float, float] = (0.6, 0.95)  # metal reflectance (value)
    mirror_saturation_range: tuple[float, float] = (0.0, 0.25)  # chrome to tinted metal
    plain_saturation_range: tuple[float, float] = (0.2, 0.9)
    plain_value_range: tuple[float, float] = (0.35, 1.0)
    # Light: the ambient sky's share of a white surface's brightness when it faces every light,
    # and the exposure that scales everything (1 = that surface at exactly 1, white).
    ambient: float = 0.35
    exposure: float = 2.1
    # Side (px) of each face of the per-scene cube map mirrored by glossy and mirror objects.
    environment_size: int = 64
    # The cube map shows the box's walls only (the default: its six faces redraw 12 triangles
    # instead of the whole scene, ~3x cheaper per scene at 64 px) or the objects too.
    environment_objects: bool = False


def validate_materials(m: MaterialConfig, check) -> None:
    """Value checks; ``check(ok, key, value, why)`` raises the config's one-line error."""
    check(m.mode in MATERIAL_MODES, "materials.mode", m.mode, f"choose from {MATERIAL_MODES}")
    shares = m.kind_shares
    check(len(shares) == 4 and all(math.isfinite(s) and s >= 0 for s in shares)
          and abs(sum(shares) - 1.0) < 1e-6, "materials.kind_shares", shares,
          f"need four shares >= 0 of {MATERIAL_KINDS} summing to 1")
    check(0.0 <= m.glossy_textured_share <= 1.0, "materials.glossy_textured_share",
          m.glossy_textured_share, "must be in [0, 1]")
    for key, lo, hi in (("glossy_roughness_range", 0.0, 1.0), ("glossy_f0_range", 0.0, 1.0),
                        ("mirror_roughness_range", 0.0, 1.0), ("mirror_f0_range", 0.0, 1.0),
                        ("mirror_saturation_range", 0.0, 1.0),
                        ("plain_saturation_range", 0.0, 1.0), ("plain_value_range", 0.0, 1.0)):
        r = getattr(m, key)
        check(len(r) == 2 and all(math.isfinite(x) for x in r) and lo <= r[0] <= r[1] <= hi,
              f"materials.{key}", r, f"need (min, max) with {lo} <= min <= max <= {hi}")
    check(0.0 <= m.ambient <= 1.0, "materials.ambient", m.ambient, "must be in [0, 1]")
    check(0.0 < m.exposure <= 16.0, "materials.exposure", m.exposure, "must be in (0, 16]")
    check(8 <= m.environment_size <= 1024 and not m.environment_size & (m.environment_size - 1),
          "materials.environment_size", m.environment_size, "a power of two in [8, 1024]")
