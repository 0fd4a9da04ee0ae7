"""A scene with materials as the renderer's material program draws it (pure numpy).

Instead of meshes transformed to the world and merged per texture on the CPU (what
:func:`meshes.scene_meshes` does for matte scenes), each primitive is one :class:`Draw` of
its kind's cached template (:mod:`stillbox_gen.world.mesh_templates`, uploaded once per GL
context) with its object-to-world transform, shape coefficients and material as per-draw
data; the vertex stage puts the vertex in the world. What is built per scene is a few numbers
per primitive (vectorised over the scene) and one small mesh: the six walls (and any
primitive without a template, carried as-is).

Draw order: primitives by distance of their centre from ``env_origin`` (nearest first, so the
depth test rejects hidden fragments before they are shaded; the pixels do not depend on it up
to exact depth ties), walls last. Object ids: 0 for the walls, ``i + 1`` for primitive ``i``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .materials import WALL_ATTRIBUTES, Material, SceneShading
from .mesh_primitives import _positive, _segments
from .mesh_templates import BAKED_S, ZERO_T, baked_template, wall_coefficients, walls_template
from .primitives import KINDS

WALLS = ("walls",)  # template key of the box's walls (the unit box, shared by every scene)
_TEXTURED_VALUES = Material("textured").attribute_values()
_WALL_ORDER = float("inf")


@dataclass(frozen=True, eq=False)
class Draw:
    """One draw call. template: key into :attr:`SceneDraws.templates` (``("kind", name,
    segments)``: shared by every scene; ``("scene", ...)``: this scene's own); texture: id;
    first / count: the template's faces drawn; object ``(8, 4) float32``: rows 0-2 the
    ``T_world_obj`` rows (3x4), rows 3-5 ``inv(A)^T`` of its 3x3 part (normals; x, y, z, 0),
    row 6 ``s``, row 7 ``t`` (template coefficients); material ``(8,) float32``
    (:data:`materials.ATTRIBUTES`); object_id: 0 walls, ``i + 1`` primitive i."""

    template: tuple
    texture: str
    first: int
    count: int
    object: np.ndarray
    material: np.ndarray
    object_id: int


@dataclass(frozen=True, eq=False)
class SceneDraws:
    """draws: in draw order; templates: key -> :class:`MeshTemplate` for every key the draws
    use; shading: the scene's uniforms; environment: the draws the cube map shows (the walls),
    or None = :attr:`draws`. Pass the SAME object for every frame: renderers cache on it."""

    draws: tuple[Draw, ...]
    templates: dict
    shading: SceneShading
    environment: tuple[Draw, ...] | None = None

    def textures(self) -> list[str]:
        """Texture ids in first-use order."""
        return list(dict.fromkeys(d.texture for d in self.draws))


def _draw(template, texture, first, count, obj, material, object_id) -> Draw:
    """``Draw(...)`` from fields of the right types, without the frozen dataclass's per-field
    ``object.__setattr__`` (a scene has a few dozen draws)."""
    d = object.__new__(Draw)
    d.__dict__.update(template=template, texture=texture, first=first, count=count, object=obj,
                      material=material, object_id=object_id)
    return d


def _object_rows(T: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` T_world_obj, ``(N, 4)`` s, t -> ``(N, 8, 4) float32`` (see :class:`Draw`)."""
    A = T[:, :3, :3]
    det = np.linalg.det(A)
    if not np.all(det > 0):
        raise ValueError(f"transforms must have det > 0 (no mirroring), got det={det.min()}")
    out = np.zeros((len(T), 8, 4))
    out[:, :3] = T[:, :3]
    out[:, 3:6, :3] = np.linalg.inv(A).transpose(0, 2, 1)  # n' = inv(A)^T n
    out[:, 6], out[:, 7] = s, t
    return out.astype(np.float32)


def scene_draws(scene, cfg, env_origin) -> SceneDraws:
    """The draws of ``scene`` (walls + ``scene.primitives`` with their ``.material``; None =
    textured) under material config ``cfg`` (``core.material_config.MaterialConfig``: ambient,
    exposure, environment size, environment_objects); ``env_origin`` ``(3,)``: the world
    point (m) the cube map is seen from."""
    box = scene.box
    mid = np.asarray(env_origin, np.float64).reshape(3)
    if len(box.textures) != 6:
        raise ValueError(f"a box needs 6 wall textures, got {box.textures!r}")
    e = np.array([_positive("box extent", x) for x in box.extents], np.float64)
    templates: dict = {WALLS: walls_template()}
    prims = scene.primitives
    n = len(prims)
    # One transform per primitive, then the six walls' (the unit box scaled, then placed).
    T = np.empty((n + 6, 4, 4))
    s, t = np.zeros((n + 6, 4)), np.zeros((n + 6, 4))
    keys, segs, coefs = [], {}, []
    for i, p in enumerate(prims):
        rec = KINDS[p.kind]
        seg = segs.get((p.kind, p.segments))
        if seg is None:
            seg = segs[p.kind, p.segments] = (
                _segments(p.kind, p.segments, rec.n_segments) if rec.n_segments else ())
        coef = rec.coefficients(p.params, seg) if rec.template is not None else None
        if coef is None:  # no template fits: this primitive's own mesh, in its object frame
            key = ("scene", i)
            templates[key] = baked_template(rec.mesh(p.params, seg))
            coef = (BAKED_S, ZERO_T)
        else:
            key = ("kind", p.kind, seg)
            if key not in templates:
                templates[key] = rec.template(seg)
        keys.append(key)
        coefs.append(coef)
    if n:  # one assignment each (the same values as row by row)
        T[:n] = [p.T_world_obj for p in prims]
        s[:n], t[:n] = [c[0] for c in coefs], [c[1] for c in coefs]
    T[n:] = box.T_world_box
    T[n:, :3, :3] *= e
    s[n:] = BAKED_S
    t[n:] = wall_coefficients(e, _positive("texture_scale", box.texture_scale))
    rows = _object_rows(T, s, t)
    dist = np.linalg.norm(T[:n, :3, 3] - mid, axis=1)
    # every primitive's material row at once (float32 of the same values as attributes())
    mats = np.array([_TEXTURED_VALUES if p.material is None else p.material.attribute_values()
                     for p in prims], np.float32).reshape(n, len(_TEXTURED_VALUES))
    draws = [_draw(keys[i], str(prims[i].texture), 0, templates[keys[i]].num_faces, rows[i],
                   mats[i], i + 1)
             for i in np.argsort(dist, kind="stable").tolist()]
    wall_draws = tuple(_draw(WALLS, str(tex), 2 * k, 2, rows[n + k], WALL_ATTRIBUTES, 0)
                       for k, tex in enumerate(box.textures))
    lights = getattr(scene, "lights", ())
    reflects = any(p.material is not None and p.material.reflection for p in prims)
    shading = SceneShading(
        np.array([lt.direction for lt in lights], np.float32).reshape(-1, 3),
        np.array([lt.intensity for lt in lights], np.float32),
        float(cfg.ambient), float(cfg.exposure), mid,
        int(cfg.environment_size) if reflects else 0)
    return SceneDraws(tuple(draws) + wall_draws, templates, shading,
                      None if cfg.environment_objects else wall_draws)

