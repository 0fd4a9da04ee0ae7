"""Pure numpy rigid-body and camera helpers (conventions: docs/conventions.md).

Rotations are ``(3, 3) float64`` matrices; quaternions ``[w, x, y, z]`` scalar first with
``w >= 0``; transforms ``T_a_b`` are ``(4, 4) float64`` with ``p_a = T_a_b @ p_b``.
"""

from __future__ import annotations

import math

import numpy as np


def skew(w: np.ndarray) -> np.ndarray:
    """``[w]x``: ``(3,)`` -> ``(3, 3)`` with ``skew(w) @ x == cross(w, x)``."""
    x, y, z = np.asarray(w, dtype=np.float64)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (axis * angle, radians) ``(3,)`` -> ``(3, 3)``."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    theta = float(np.linalg.norm(rotvec))
    k = skew(rotvec)
    if theta < 1e-8:
        return np.eye(3) + k + 0.5 * k @ k
    return (
        np.eye(3) + (math.sin(theta) / theta) * k + ((1.0 - math.cos(theta)) / theta**2) * (k @ k)
    )


def so3_log(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`so3_exp` for angles in [0, pi): ``(3, 3)`` -> rotation vector ``(3,)``."""
    q = quat_from_matrix(R)
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * math.atan2(s, q[0])
    return q[1:] / s * angle


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation -> unit quaternion ``[w, x, y, z]`` with ``w >= 0``."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    # Shepperd's method: pick the largest diagonal term for numerical stability.
    cands = [tr, R[0, 0], R[1, 1], R[2, 2]]
    i = int(np.argmax(cands))
    if i == 0:
        w = math.sqrt(max(1.0 + tr, 0.0)) / 2
        q = [
            w,
            (R[2, 1] - R[1, 2]) / (4 * w),
            (R[0, 2] - R[2, 0]) / (4 * w),
            (R[1, 0] - R[0, 1]) / (4 * w),
        ]
    elif i == 1:
        x = math.sqrt(max(1.0 + R[0, 0] - R[1, 1] - R[2, 2], 0.0)) / 2
        q = [
            (R[2, 1] - R[1, 2]) / (4 * x),
            x,
            (R[0, 1] + R[1, 0]) / (4 * x),
            (R[0, 2] + R[2, 0]) / (4 * x),
        ]
    elif i == 2:
        y = math.sqrt(max(1.0 - R[0, 0] + R[1, 1] - R[2, 2], 0.0)) / 2
        q = [
            (R[0, 2] - R[2, 0]) / (4 * y),
            (R[0, 1] + R[1, 0]) / (4 * y),
            y,
            (R[1, 2] + R[2, 1]) / (4 * y),
        ]
    else:
        z = math.sqrt(max(1.0 - R[0, 0] - R[1, 1] + R[2, 2], 0.0)) / 2
        q = [
            (R[1, 0] - R[0, 1]) / (4 * z),
            (R[0, 2] + R[2, 0]) / (4 * z),
            (R[1, 2] + R[2, 1]) / (4 * z),
            z,
        ]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0 else q


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` -> ``(3, 3)`` rotation."""
    # Python floats: the same IEEE double operations as on numpy scalars, at a third the cost
    w, x, y, z = (np.asarray(q, dtype=np.float64) / np.linalg.norm(q)).tolist()
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(3, 3)``, ``(3,)`` -> ``(4, 4)`` homogeneous transform."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid ``(..., 4, 4)`` transform, exact for rotations."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniformly random rotation (from a uniform unit quaternion)."""
    q = rng.normal(size=4)
    return matrix_from_quat(q / np.linalg.norm(q))


def random_unit_vector(rng: np.random.Generator) -> np.ndarray:
    """Uniform direction on the unit sphere, ``(3,) float64``."""
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def random_direction_in_cone(rng: np.random.Generator, max_angle_deg: float) -> np.ndarray:
    """Uniform direction on the spherical cap within ``max_angle_deg`` of +z, ``(3,) float64``.

    180 degrees is the whole sphere and uses :func:`random_unit_vector` (the same draws as
    before the cap existed, so datasets generated without it stay reproducible)."""
    if max_angle_deg >= 180.0:
        return random_unit_vector(rng)
    u, v = rng.uniform(size=2)
    cos_t = 1.0 - u * (1.0 - math.cos(math.radians(max_angle_deg)))
    sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
    phi = 2.0 * math.pi * v
    return np.array([sin_t * math.cos(phi), sin_t * math.sin(phi), cos_t])


def focal_from_fov(width: int, hfov_deg: float) -> float:
    """Focal length in pixels: ``f = W / (2 tan(hfov / 2))``."""
    return width / (2.0 * math.tan(math.radians(hfov_deg) / 2.0))


def intrinsics_from_fov(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """``(3, 3) float64`` K: square pixels, principal point ``(W/2, H/2)`` (pixel centres at
    integer coordinates; see docs/conventions.md)."""
    f = focal_from_fov(width, hfov_deg)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K of an image resized by factors ``(sx, sy)``, with pixel centres at integer coordinates:
    ``f' = s f`` and ``c' = s (c + 0.5) - 0.5``."""
    K2 = np.array(K, dtype=np.float64, copy=True)
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = sx * (K[0, 2] + 0.5) - 0.5
    K2[1, 2] = sy * (K[1, 2] + 0.5) - 0.5
    return K2
