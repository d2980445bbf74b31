"""The pedestrian's motion: Helbing-Molnar social force with a keep-right bias (vectorised numpy).

    dv/dt = (v0 e_goal - v) / tau + sum_j A exp((r_ij - d_ij) / B) n_ij + walls + keep_right

The robot does not reciprocate, so the pedestrian alone would often freeze face to face with it in a 3 m
hallway; a lateral pull to its own right (it walks towards -x, so +y) when the robot is ahead makes the
two pass each other, as in the paper's runs.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SocialForcePedestrian"]


class SocialForcePedestrian:
    """A disc of radius ``radius`` walking from ``start`` to ``goal`` in the hallway |y| <= half_width."""

    def __init__(
        self,
        start,
        goal,
        speed: float = 1.0,
        radius: float = 0.25,
        half_width: float = 1.5,
        tau: float = 0.5,
        A: float = 2.0,
        B: float = 0.3,
        wall_A: float = 3.0,
        wall_B: float = 0.15,
        keep_right: float = 1.2,
        max_speed: float = 1.4,
    ) -> None:
        if speed <= 0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self.pos = np.asarray(start, dtype=np.float64).copy()
        self.goal = np.asarray(goal, dtype=np.float64).copy()
        self.vel = np.zeros(2)
        self.speed, self.radius, self.half_width = float(speed), float(radius), float(half_width)
        self.tau, self.A, self.B, self.wall_A, self.wall_B = tau, A, B, wall_A, wall_B
        self.keep_right, self.max_speed = keep_right, max_speed
        self.arrived = False

    def force(self, discs: np.ndarray) -> np.ndarray:
        """Total social force for obstacle/robot discs ``[n, 3]`` of (x, y, radius)."""
        to_goal = self.goal - self.pos
        dist_goal = np.linalg.norm(to_goal)
        desired = self.speed * to_goal / max(dist_goal, 1e-9)
        f = (desired - self.vel) / self.tau
        if len(discs):
            diff = self.pos[None, :] - discs[:, :2]
            d = np.linalg.norm(diff, axis=1)
            n = diff / np.maximum(d, 1e-9)[:, None]
            f += ((self.A * np.exp((self.radius + discs[:, 2] - d) / self.B))[:, None] * n).sum(0)
        # walls at y = +-half_width
        for side in (1.0, -1.0):
            gap = self.half_width - side * self.pos[1] - self.radius
            f[1] += -side * self.wall_A * np.exp(-max(gap, 0.0) / self.wall_B)
        # keep right (+y for a walker heading -x) while something is ahead within 5 m
        heading = np.sign(to_goal[0]) or 1.0
        if len(discs):
            ahead = (discs[:, 0] - self.pos[0]) * heading
            if np.any((ahead > 0) & (ahead < 5.0)):
                f[1] += -heading * self.keep_right
        return f

    def step(self, dt: float, discs: np.ndarray) -> None:
        if self.arrived:
            self.vel[:] = 0.0
            return
        self.vel += self.force(np.asarray(discs, dtype=np.float64).reshape(-1, 3)) * dt
        sp = np.linalg.norm(self.vel)
        if sp > self.max_speed:
            self.vel *= self.max_speed / sp
        self.pos += self.vel * dt
        lim = self.half_width - self.radius
        self.pos[1] = np.clip(self.pos[1], -lim, lim)
        if np.linalg.norm(self.goal - self.pos) < 0.3:
            self.arrived = True
            self.vel[:] = 0.0
