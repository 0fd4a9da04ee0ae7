"""``verify``'s checks of the extra ground truth files of one scene (``dataset.extras``).

Per listed file: it stays inside the shard, exists and decodes to its shape and type; normals
are unit vectors (or 0 = nothing hit) pointing towards the camera where depth is known;
instance ids are 0 (walls), 1..N (the scene description's N primitives) or 65535 (nothing);
flow equals the flow recomputed from the stored depth, poses and K (:mod:`world.flow`) to
1e-3 px, NaN where it is NaN: a flow file that does not match its frame's depth and motion is
a problem.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.safepath import is_inside
from ..dataset import extras
from ..dataset.decode import DatasetError, load_depth, load_extra
from ..world.flow import forward_flow
from ..world.label_mesh import NO_HIT

FLOW_TOLERANCE = 1e-3  # px: float32 rounding of a recomputation is far below it


def check_scene_extras(d: Path, e: dict, label: str, W: int, H: int,
                       problems: list[str]) -> set[str]:
    """Check every extra file of scene entry ``e`` (schema-checked) in shard folder ``d``;
    append problems; return the names it listed (for the "not listed" check)."""
    seen: set[str] = set()
    for output in extras.OUTPUTS:
        for k, name in enumerate(e.get(output, ())):
            seen.add(name)
            p = d / name
            if not is_inside(p, d):
                problems.append(f"{label}: {p} resolves outside {d} (symlink leaving the "
                                "dataset)")
                continue
            if not p.is_file():
                problems.append(f"{p}: missing {output} file")
                continue
            try:
                a = load_extra(output, p, (W, H))
                why = _content_problem(output, a, d, e, k, W, H)
            except DatasetError as err:
                why = str(err).removeprefix(f"{p}: ")
            if why:
                problems.append(f"{p}: {why}")
    return seen


def _depth(d: Path, e: dict, k: int, W: int, H: int) -> np.ndarray:
    return load_depth(d / e["depth"][k], (H, W))


def _content_problem(output, a, d, e, k, W, H) -> str | None:
    if output == "instances":
        n = len((e.get("scene") or {}).get("primitives", ()))
        bad = (a > n) & (a != NO_HIT)
        return f"{int(bad.sum())} instance ids above {n} primitives" if bad.any() else None
    if output == "normals":
        norm = np.linalg.norm(a, axis=-1)
        bad = (np.abs(norm - 1) > 1e-3) & (norm != 0)
        if bad.any():
            return f"{int(bad.sum())} normals neither unit length nor 0"
        if "intrinsics" not in e:
            return None
        K, z = np.asarray(e["intrinsics"], np.float64), _depth(d, e, k, W, H)
        u, v = np.meshgrid((np.arange(W) - K[0, 2]) / K[0, 0], (np.arange(H) - K[1, 2]) / K[1, 1])
        away = (a[..., 0] * u + a[..., 1] * v + a[..., 2]) > 0  # n . ray > 0: faces away
        away &= (z > 0) & (norm > 0)
        # interpolated normals of curved surfaces may tilt past a silhouette: a few pixels
        return f"{int(away.sum())} normals point away from the camera" if (
            away.mean() > 0.01) else None
    if "poses" not in e or "intrinsics" not in e:
        return None  # nothing to recompute the flow from
    P, K = np.asarray(e["poses"], np.float64), np.asarray(e["intrinsics"], np.float64)
    want = forward_flow(_depth(d, e, k, W, H), K, P[k], P[k + 1])
    nan = np.isnan(want)
    if not np.array_equal(nan, np.isnan(a)):
        return "flow is NaN where the depth and poses give a flow (or the reverse)"
    err = float(np.max(np.abs(a[~nan] - want[~nan]), initial=0.0))
    return (f"flow differs from the one of the stored depth, poses and K by {err:.3g} px"
            if err > FLOW_TOLERANCE else None)
