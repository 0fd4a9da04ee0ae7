"""Forward optical flow of a static scene from depth, intrinsics and poses (pure numpy).

Frame k's pixel ``(u, v)`` (integer coordinates = pixel centres, docs/conventions.md) with
planar z-depth ``z`` is the camera point ``X_k = z K^-1 (u, v, 1)``; it moves to
``X_k1 = T_k1_k X_k`` (``T_k1_k = inv(T_world_cam[k+1]) T_world_cam[k]``) and projects to
``(u', v') = (fx X/Z + cx, fy Y/Z + cy)``. The flow is ``(u' - u, v' - v)`` in pixels:
exact for the static scene (the only motion is the camera's), to float32 rounding.

It is the motion of the surface frame k sees, wherever it goes: at an occlusion (the point is
hidden in frame k+1 by something nearer), for a point leaving the image, and next to a
disocclusion, it is not what frame k+1 shows at ``(u', v')``. NaN where frame k sees nothing
(depth 0 or not finite) or the point is at or behind frame k+1's camera plane (Z <= 0).
"""

from __future__ import annotations

import numpy as np


def forward_flow(depth: np.ndarray, K: np.ndarray, T_world_cam_k: np.ndarray,
                 T_world_cam_k1: np.ndarray) -> np.ndarray:
    """``depth (H, W)`` z-depth of frame k (metres), ``K (3, 3)``, the two ``(4, 4)``
    T_world_cam -> ``flow (H, W, 2) float32``: ``[..., 0]`` = du (right), ``[..., 1]`` = dv
    (down), pixels; NaN as in the module docstring. float64 inside."""
    z = np.asarray(depth, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    H, W = z.shape
    T = np.linalg.inv(np.asarray(T_world_cam_k1, np.float64)) @ np.asarray(T_world_cam_k,
                                                                             np.float64)
    R, t = T[:3, :3], T[:3, 3]
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    u = np.arange(W, dtype=np.float64)[None, :]
    v = np.arange(H, dtype=np.float64)[:, None]
    y = (v - cy) / fy  # K^-1 (u, v, 1) = (x, y, 1), K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]
    x = (u - cx - s * y) / fx
    # X_k1 = R (z (x, y, 1)) + t = z (R[:, 0] x + R[:, 1] y + R[:, 2]) + t, per component:
    # elementwise on (H, W) planes, ~5x faster than a (H W, 3) @ (3, 3) product
    X, Y, Z = (z * (R[i, 0] * x + R[i, 1] * y + R[i, 2]) + t[i] for i in range(3))
    ok = np.isfinite(z) & (z > 0) & (Z > 0)
    inv = 1.0 / np.where(ok, Z, 1.0)
    flow = np.empty((H, W, 2), np.float32)
    flow[..., 0] = np.where(ok, (fx * X + s * Y) * inv + cx - u, np.nan)
    flow[..., 1] = np.where(ok, fy * Y * inv + cy - v, np.nan)
    return flow


def sequence_flow(depth: np.ndarray, K: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """``depth (N, H, W)``, ``K (3, 3)``, ``poses (N, 4, 4)`` T_world_cam -> ``(N - 1, H, W, 2)
    float32``: entry k is :func:`forward_flow` from frame k to k + 1 (the last frame has none)."""
    n = len(poses)
    out = np.empty((max(n - 1, 0),) + np.shape(depth)[1:] + (2,), np.float32)
    for k in range(n - 1):
        out[k] = forward_flow(depth[k], K, poses[k], poses[k + 1])
    return out
