"""Camera motion: constant world-frame velocity and constant angular velocity
(docs/conventions.md, "Motion model").

Pure numpy, deterministic given the rng. World = camera frame of frame 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..core.config import TrajectoryConfig
from .geometry import (
    quat_from_matrix,
    random_direction_in_cone,
    random_unit_vector,
    so3_exp,
)


@dataclass(frozen=True)
class Motion:
    """One sequence's motion.

    velocity: ``(3,) float64`` m/s, world frame. angular_velocity: ``(3,) float64`` rad/s.
    time_step: seconds between frames. num_frames: frames in the sequence.
    """

    velocity: np.ndarray
    angular_velocity: np.ndarray
    time_step: float
    num_frames: int

    @property
    def times(self) -> np.ndarray:
        """``(N,) float64`` frame times ``k * dt``."""
        return np.arange(self.num_frames, dtype=np.float64) * self.time_step

    @property
    def displacement_per_frame(self) -> float:
        return float(np.linalg.norm(self.velocity) * self.time_step)

    @property
    def angular_speed(self) -> float:
        return float(np.linalg.norm(self.angular_velocity))

    @property
    def has_rotation(self) -> bool:
        return bool(np.any(self.angular_velocity != 0.0))

    def positions(self) -> np.ndarray:
        """``(N, 3) float64`` camera centres in the world frame: ``c(t) = v t``."""
        return self.times[:, None] * self.velocity[None, :]

    def rotations(self) -> np.ndarray:
        """``(N, 3, 3) float64`` ``R_world_cam(t) = exp(t [w]x)`` (a fresh array)."""
        return self._frames[0].copy()

    def poses(self) -> np.ndarray:
        """``(N, 4, 4) float64`` ``T_world_cam`` per frame; frame 0 is the identity."""
        T = np.zeros((self.num_frames, 4, 4))
        T[:, :3, :3], T[:, :3, 3], T[:, 3, 3] = self._frames[0], self.positions(), 1.0
        return T  # = make_transform(R_k, c_k) per frame, stacked

    def quaternions(self) -> np.ndarray:
        """``(N, 4) float64`` ``[w, x, y, z]`` of ``R_world_cam`` per frame."""
        return self._frames[1].copy()

    @cached_property
    def _frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Rotations and their quaternions, computed once per motion (poses, quaternions and
        the metadata all need them; each is Rodrigues / Shepperd per frame, in Python).
        Without rotation both are what the formulas give for a zero rotation vector, exactly:
        the identity and ``[1, 0, 0, 0]`` (all zeros +0.0)."""
        if not self.has_rotation:
            quat = np.zeros((self.num_frames, 4))
            quat[:, 0] = 1.0
            R = np.zeros((self.num_frames, 3, 3))  # np.eye(3) per frame (no broadcast_to: slow)
            R[:, _DIAG, _DIAG] = 1.0
            return R, quat
        R = np.stack([so3_exp(t * self.angular_velocity) for t in self.times])
        return R, np.stack([quat_from_matrix(r) for r in R])

    def path_end(self) -> np.ndarray:
        """``(3,)`` camera centre at the last frame (the path is the segment 0 -> path_end)."""
        return self.velocity * self.time_step * (self.num_frames - 1)


_DIAG = [0, 1, 2]


def sample_motion(rng: np.random.Generator, cfg: TrajectoryConfig) -> Motion:
    """Draw one motion. Translation is drawn first and always with the same number of draws,
    so changing only the rotation settings keeps the translation (controlled studies)."""
    direction = random_direction_in_cone(rng, cfg.max_heading_deg)
    lo, hi = cfg.displacement_range
    displacement = float(rng.uniform(lo, hi)) if hi > lo else float(lo)
    velocity = direction * displacement / cfg.time_step

    axis = random_unit_vector(rng)
    u = float(rng.uniform())  # always drawn: keeps the stream aligned across rotation modes
    if cfg.rotation == "off":
        speed = 0.0
    elif cfg.rotation == "fixed":
        speed = float(cfg.angular_speed)
    else:
        a, b = cfg.angular_speed_range
        speed = a + (b - a) * u
    return Motion(velocity, axis * speed, float(cfg.time_step), int(cfg.num_frames))
