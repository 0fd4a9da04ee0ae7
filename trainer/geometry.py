"""Pure, batched torch camera geometry (conventions: docs/conventions.md).

Everything here is a pure function of its tensor arguments, works in float32 or float64 (the
output dtype follows the inputs) on any device, and is differentiable wherever the maths is.
The public transforms, warps and rotation maps are :func:`trainer.precision.fp32`: under bf16
autocast they still compute in float32 (bf16/fp16 inputs are cast), never in bf16.

Shapes and frames:

- images ``(B, C, H, W)``; depth ``(B, 1, H, W)`` planar z-depth in metres (or in nominal-
  displacement units, the geometry does not care); points ``(B, 3, H, W)`` in a camera frame
  (OpenCV axes: x right, y down, z forward);
- ``K`` ``(B, 3, 3)`` intrinsics; pixel ``(u, v)`` = (column, row); **integer coordinates are
  pixel centres** (pixel ``(0, 0)`` is centred at ``(0, 0)``, the image spans
  ``[-0.5, W-0.5] x [-0.5, H-0.5]``);
- ``T_a_b`` ``(B, 4, 4)`` maps frame-b coordinates to frame a: ``p_a = T_a_b @ p_b``;
  ``R_a_b`` ``(B, 3, 3)`` is its rotation block.

Pose vectors (:func:`pose_vec_to_mat`): ``(B, 6) = [tx, ty, tz, rx, ry, rz]``, translation
first, then the rotation vector (axis * angle, radians); the matrix is ``[[exp([r]x), t], [0, 1]]``,
i.e. ``p' = exp([r]x) p + t``. Which frames the matrix maps between is the caller's to say (the
unsupervised method documents its choice in docs/unsupervised.md).

Sampling: ``grid_sample`` with ``align_corners=False``, where pixel centre ``i`` of a size-``W``
axis sits at the normalised coordinate ``(2 i + 1) / W - 1`` (so ``i = -0.5`` and ``W - 0.5``
are the image edges at -1 and +1). A warped pixel is *valid* when its source point lies in front
of the camera and inside ``[0, W-1] x [0, H-1]``, the region where bilinear interpolation uses
only real pixels (no zero padding leaks into the loss).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from .precision import fp32

# Points closer than this to the camera plane (same units as depth) are treated as invalid.
_Z_EPS = 1e-6
# Slack on the validity bounds, in pixels, so that an exact identity warp (which round-trips
# through the normalised coordinates with float rounding) keeps its border pixels valid.
_BOUNDS_TOL = 1e-3


def pixel_grid(
    H: int, W: int, *, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
) -> torch.Tensor:
    """Homogeneous pixel-centre coordinates ``(3, H, W)``: channel 0 is ``u`` (column
    ``0..W-1``), channel 1 is ``v`` (row ``0..H-1``), channel 2 is 1."""
    v, u = torch.meshgrid(
        torch.arange(H, dtype=dtype, device=device),
        torch.arange(W, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([u, v, torch.ones_like(u)], dim=0)


def backproject(depth: torch.Tensor, K_inv: torch.Tensor) -> torch.Tensor:
    """Camera-frame points of every pixel: ``depth (B, 1, H, W)``, ``K_inv (B, 3, 3)`` ->
    ``(B, 3, H, W)`` with ``p = depth * K_inv @ [u, v, 1]`` (planar depth: ``p_z = depth``)."""
    B, _, H, W = depth.shape
    pix = pixel_grid(H, W, dtype=depth.dtype, device=depth.device).reshape(1, 3, H * W)
    rays = K_inv.to(depth.dtype) @ pix  # (B, 3, H*W)
    return rays.reshape(B, 3, H, W) * depth


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply ``T_a_b (B, 4, 4)`` to frame-b points ``(B, 3, H, W)`` -> frame-a points."""
    B, _, H, W = points.shape
    flat = points.reshape(B, 3, H * W)
    out = T[:, :3, :3] @ flat + T[:, :3, 3:4]
    return out.reshape(B, 3, H, W)


def project(points: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pixel coordinates ``(B, 2, H, W)`` (``u``, ``v``) of camera-frame points
    ``(B, 3, H, W)`` through ``K (B, 3, 3)``: ``(u, v, 1) ~ K p``. Depths below a tiny epsilon are
    clamped before the division (the result is then meaningless: check ``points[:, 2] > 0``)."""
    B, _, H, W = points.shape
    p = K.to(points.dtype) @ points.reshape(B, 3, H * W)
    z = p[:, 2:3].clamp(min=_Z_EPS)
    return (p[:, :2] / z).reshape(B, 2, H, W)


def sample_image(img: torch.Tensor, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinearly sample ``img (B, C, H, W)`` at pixel coordinates ``uv (B, 2, H', W')`` ->
    ``(sampled (B, C, H', W'), in_bounds (B, 1, H', W') bool)``; out-of-image samples read 0."""
    _, _, H, W = img.shape
    u, v = uv[:, 0], uv[:, 1]
    grid = torch.stack([(2.0 * u + 1.0) / W - 1.0, (2.0 * v + 1.0) / H - 1.0], dim=-1)
    out = F.grid_sample(img, grid.to(img.dtype), mode="bilinear", padding_mode="zeros",
                        align_corners=False)
    inb = (u >= -_BOUNDS_TOL) & (u <= W - 1 + _BOUNDS_TOL)
    inb = inb & (v >= -_BOUNDS_TOL) & (v <= H - 1 + _BOUNDS_TOL)
    return out, inb.unsqueeze(1)


@fp32
def inverse_warp(
    src_img: torch.Tensor, depth_tgt: torch.Tensor, T_src_tgt: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Resample the source image into the target view.

    ``src_img (B, C, H, W)``, ``depth_tgt (B, 1, H, W)`` (target z-depth), ``T_src_tgt (B, 4, 4)``
    (target-frame points -> source frame), ``K (B, 3, 3)`` shared by both views. Returns
    ``(warped (B, C, H, W), valid (B, 1, H, W) bool)`` with
    ``warped(p_t) = src(K T_src_tgt (depth(p_t) K^-1 p_t))``; valid = positive target depth,
    source point in front of the camera and inside the source image.
    """
    K = K.to(depth_tgt.dtype)
    pts_tgt = backproject(depth_tgt, torch.linalg.inv(K))
    pts_src = transform_points(T_src_tgt.to(depth_tgt.dtype), pts_tgt)
    uv = project(pts_src, K)
    warped, inb = sample_image(src_img, uv)
    valid = inb & (pts_src[:, 2:3] > _Z_EPS) & (depth_tgt > 0)
    return warped, valid


@fp32
def rotation_warp(
    src_img: torch.Tensor, R_src_tgt: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation-only (infinite-homography) warp, used for stabilisation; needs no depth.

    ``warped(p_t) = src(K R_src_tgt K^-1 p_t)``: the source image as seen by a camera at the
    source's centre with the target's orientation. ``src_img (B, C, H, W)``, ``R_src_tgt
    (B, 3, 3)``, ``K (B, 3, 3)`` -> ``(warped (B, C, H, W), valid (B, 1, H, W) bool)``. Equals
    :func:`inverse_warp` with any depth when the translation is zero.
    """
    B, _, H, W = src_img.shape
    dtype = R_src_tgt.dtype if R_src_tgt.is_floating_point() else src_img.dtype
    K = K.to(dtype)
    Hm = K @ R_src_tgt.to(dtype) @ torch.linalg.inv(K)  # (B, 3, 3)
    pix = pixel_grid(H, W, dtype=dtype, device=src_img.device).reshape(1, 3, H * W)
    p = (Hm @ pix).reshape(B, 3, H, W)
    z = p[:, 2:3]
    uv = p[:, :2] / z.clamp(min=_Z_EPS)
    warped, inb = sample_image(src_img, uv)
    return warped, inb & (z > _Z_EPS)


def scale_intrinsics(K: torch.Tensor, sx: float, sy: float) -> torch.Tensor:
    """K ``(..., 3, 3)`` of images resized by ``(sx, sy)`` with pixel centres at integer
    coordinates: ``f' = s f``, ``c' = s (c + 0.5) - 0.5`` (same as
    ``stillbox_gen.world.geometry.scale_intrinsics``)."""
    K2 = K.clone()
    K2[..., 0, 0] = K[..., 0, 0] * sx
    K2[..., 1, 1] = K[..., 1, 1] * sy
    K2[..., 0, 2] = sx * (K[..., 0, 2] + 0.5) - 0.5
    K2[..., 1, 2] = sy * (K[..., 1, 2] + 0.5) - 0.5
    return K2


def skew(w: torch.Tensor) -> torch.Tensor:
    """``[w]x``: ``(..., 3)`` -> ``(..., 3, 3)`` with ``skew(w) @ x == cross(w, x)``."""
    x, y, z = w.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*w.shape[:-1], 3, 3)


@fp32
def so3_exp(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues: rotation vectors ``(..., 3)`` (axis * angle, radians) -> ``(..., 3, 3)``.

    Uses Taylor series near zero so that values and gradients are finite at the identity."""
    th2 = (rotvec * rotvec).sum(-1, keepdim=True).unsqueeze(-1)  # (..., 1, 1)
    small = th2 < 1e-6
    th2_safe = torch.where(small, torch.ones_like(th2), th2)
    th = th2_safe.sqrt()
    a = torch.where(small, 1.0 - th2 / 6.0 + th2 * th2 / 120.0, torch.sin(th) / th)
    b = torch.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - torch.cos(th)) / th2_safe)
    k = skew(rotvec)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device)
    return eye + a * k + b * (k @ k)


@fp32
def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`so3_exp` for angles in ``[0, pi]``: ``(..., 3, 3)`` -> ``(..., 3)``.

    Away from pi the vector comes from the antisymmetric part (``sin(theta) n``); near pi, where
    that vanishes, the axis comes from the symmetric part ``(1 - cos theta) n n^T`` with the sign
    taken from the antisymmetric part."""
    w = 0.5 * torch.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        dim=-1,
    )
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cos = ((tr - 1.0) * 0.5).clamp(-1.0, 1.0)
    s = w.norm(dim=-1)
    theta = torch.atan2(s, cos)
    small = s < 1e-6
    s_safe = torch.where(small, torch.ones_like(s), s)
    factor = torch.where(small, 1.0 + theta * theta / 6.0, theta / s_safe)
    out = w * factor.unsqueeze(-1)
    # Near pi: axis from the symmetric part, column with the largest diagonal entry.
    near_pi = cos < -0.99
    if bool(near_pi.any()):
        eye = torch.eye(3, dtype=R.dtype, device=R.device)
        one_m_cos = (1.0 - cos).clamp(min=1e-12)[..., None, None]
        nnT = (0.5 * (R + R.transpose(-1, -2)) - cos[..., None, None] * eye) / one_m_cos
        idx = torch.diagonal(nnT, dim1=-2, dim2=-1).argmax(-1)  # (...)
        col = torch.gather(nnT, -1, idx[..., None, None].expand(*nnT.shape[:-1], 1)).squeeze(-1)
        diag = torch.gather(torch.diagonal(nnT, dim1=-2, dim2=-1), -1, idx[..., None])
        n = col / diag.clamp(min=1e-12).sqrt()
        sign = torch.where((n * w).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(R.dtype)
        out = torch.where(near_pi[..., None], n * sign * theta[..., None], out)
    return out


@fp32
def pose_vec_to_mat(vec: torch.Tensor) -> torch.Tensor:
    """``(B, 6) [t, rotvec]`` -> ``(B, 4, 4)`` ``[[so3_exp(rotvec), t], [0, 0, 0, 1]]``."""
    B = vec.shape[0]
    T = torch.zeros(B, 4, 4, dtype=vec.dtype, device=vec.device)
    T[:, :3, :3] = so3_exp(vec[:, 3:])
    T[:, :3, 3] = vec[:, :3]
    T[:, 3, 3] = 1.0
    return T


@fp32
def mat_to_pose_vec(T: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`pose_vec_to_mat`: ``(B, 4, 4)`` -> ``(B, 6) [t, rotvec]``."""
    return torch.cat([T[:, :3, 3], so3_log(T[:, :3, :3])], dim=-1)


@fp32
def make_transform(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``R (B, 3, 3)``, ``t (B, 3)`` -> ``(B, 4, 4)``."""
    B = R.shape[0]
    T = torch.zeros(B, 4, 4, dtype=R.dtype, device=R.device)
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1.0
    return T


@fp32
def invert_transform(T: torch.Tensor) -> torch.Tensor:
    """Inverse of rigid transforms ``(..., 4, 4)`` (exact: uses ``R^T``)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3:4]
    Rt = R.transpose(-1, -2)
    top = torch.cat([Rt, -Rt @ t], dim=-1)
    bottom = torch.zeros_like(T[..., 3:4, :])
    bottom[..., 3] = 1.0
    return torch.cat([top, bottom], dim=-2)


@fp32
def rotation_angle(R: torch.Tensor) -> torch.Tensor:
    """Angle (radians, ``[0, pi]``) of rotations ``(..., 3, 3)``; ``atan2`` form, accurate near
    0 and pi (unlike ``acos((tr - 1) / 2)``)."""
    return so3_log(R).norm(dim=-1)


@fp32
def gt_relative_poses(poses: torch.Tensor, tgt: torch.Tensor) -> torch.Tensor:
    """``T_i_t = inv(T_w_i) @ T_w_t`` ``(B, N, 4, 4)`` from window poses ``T_w_i (B, N, 4, 4)``
    and target positions ``tgt (B,) int64``. Rotation and translation are composed
    separately so that an unknown (NaN) translation leaves the rotation intact."""
    b = torch.arange(poses.shape[0], device=poses.device)
    R, t = poses[..., :3, :3], poses[..., :3, 3]
    Rt = R.transpose(-1, -2)
    R_rel = Rt @ R[b, tgt][:, None]
    t_rel = (Rt @ (t[b, tgt][:, None] - t)[..., None])[..., 0]
    return make_transform(R_rel.flatten(0, 1), t_rel.flatten(0, 1)).view(poses.shape)
