"""The photometric check of ``stillbox-gen verify --reproject``: do the stored poses, depth and
K warp one frame onto the next better than the usual mistakes? numpy only (no torch)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ALTERNATIVES = {  # what a wrong pose/depth often is; the stored pose must beat them all
    "no motion": lambda T: np.eye(4),
    "rotation only": lambda T: _scaled(T, 0.0),
    "half the translation (or depth x2)": lambda T: _scaled(T, 0.5),
    "twice the translation (or depth x0.5)": lambda T: _scaled(T, 2.0),
    "the opposite translation": lambda T: _scaled(T, -1.0),
    "the inverse rotation": lambda T: _with_rotation(T, T[:3, :3].T),
}


def _scaled(T: np.ndarray, s: float) -> np.ndarray:
    U = T.copy()
    U[:3, 3] *= s
    return U


def _with_rotation(T: np.ndarray, R: np.ndarray) -> np.ndarray:
    U = T.copy()
    U[:3, :3] = R
    return U


#: an alternative pose that moves the warped pixels by less than this (mean, pixels) cannot be
#: told from the stored one by image error (sub-pixel parallax of far scenes at 64 px): skipped
MIN_ALTERNATIVE_SHIFT_PX = 1.0


def reprojection(d: Path, e: dict, W: int, H: int, fov: float
                  ) -> tuple[float, float, str, tuple[int, int]] | None:
    """Warp frame j into frame i with the stored depth of i, the stored relative pose and K, and
    with each of :data:`ALTERNATIVES`; compare mean ``|I_i - warp(I_j)|`` (grey levels / 255)
    on the pixels valid for every candidate. The pair is the first and last frame (the widest
    baseline: the most parallax), or the middle two when those overlap too little. Only the
    alternatives that move the warp by >= MIN_ALTERNATIVE_SHIFT_PX on average are compared.
    Returns (stored error, best alternative's error, its name, (i, j)), None if too few pixels
    or no alternative is distinguishable."""
    from ..dataset.decode import load_depth, load_image
    from ..dataset.index import _poses_from_original
    from ..world.geometry import intrinsics_from_fov, invert_transform

    n = len(e["imgs"])
    P = np.asarray(e["poses"]) if "poses" in e else _poses_from_original(e, n)
    K = np.asarray(e["intrinsics"]) if "intrinsics" in e else intrinsics_from_fov(W, H, fov)
    for i, j in ((0, n - 1), ((n - 1) // 2, (n - 1) // 2 + 1)):
        z = load_depth(d / e["depth"][i]).astype(np.float64)
        T = invert_transform(P[j]) @ P[i]
        coords = {"stored": project(z, T, K)}
        if coords["stored"][2].mean() >= 0.2:
            break
    else:
        return None
    for name, f in ALTERNATIVES.items():
        c = project(z, f(T), K)
        valid = coords["stored"][2] & c[2]
        shift = np.hypot(c[0] - coords["stored"][0], c[1] - coords["stored"][1])[valid]
        if shift.size and shift.mean() >= MIN_ALTERNATIVE_SHIFT_PX:
            coords[name] = c
    valid = np.logical_and.reduce([c[2] for c in coords.values()])
    if len(coords) < 2 or valid.sum() < 0.2 * valid.size:
        return None
    tgt = load_image(d / e["imgs"][i]).astype(np.float64) / 255
    src = load_image(d / e["imgs"][j]).astype(np.float64) / 255
    err = {name: float(np.abs(sample(src, c) - tgt)[valid].mean()) for name, c in coords.items()}
    best = min((v, name) for name, v in err.items() if name != "stored")
    return err["stored"], best[0], best[1], (i, j)


def project(depth_t: np.ndarray, T_s_t: np.ndarray, K: np.ndarray):
    """Where each target pixel's 3-D point lands in the source: ``(us, vs, valid)``, each
    ``(H, W)`` (valid: in front and inside the source). depth_t: z-depth of the TARGET (m);
    T_s_t ``(4, 4)`` maps target-camera points to source-camera points; K ``(3, 3)``, integer
    coordinates = pixel centres."""
    H, W = depth_t.shape
    u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    X = rays * depth_t.ravel()
    Xs = T_s_t[:3, :3] @ X + T_s_t[:3, 3:4]
    p = K @ Xs
    zs = p[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        us, vs = p[0] / zs, p[1] / zs
    valid = (zs > 1e-6) & (us >= 0) & (us <= W - 1) & (vs >= 0) & (vs <= H - 1)
    return (np.where(valid, us, 0).reshape(H, W), np.where(valid, vs, 0).reshape(H, W),
            valid.reshape(H, W))


def sample(src: np.ndarray, coords) -> np.ndarray:
    """Bilinear sample of ``src (H, W, C)`` at ``coords`` from :func:`project` (valid ones)."""
    us, vs, _ = coords
    H, W = us.shape
    u0, v0 = np.floor(us).astype(int), np.floor(vs).astype(int)
    u1, v1 = np.minimum(u0 + 1, W - 1), np.minimum(v0 + 1, H - 1)
    a, b = (us - u0)[..., None], (vs - v0)[..., None]
    return ((1 - a) * (1 - b) * src[v0, u0] + a * (1 - b) * src[v0, u1]
            + (1 - a) * b * src[v1, u0] + a * b * src[v1, u1])


def warp_into(src: np.ndarray, depth_t: np.ndarray, T_s_t: np.ndarray, K: np.ndarray):
    """Inverse warp: for each target pixel, sample ``src`` where its 3-D point lands
    (:func:`project`, :func:`sample`). Returns ``(warped (H, W, C), valid (H, W) bool)``."""
    coords = project(depth_t, T_s_t, K)
    return sample(src, coords), coords[2]
