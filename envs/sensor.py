"""Depth camera -> 3 x 7 grid of obstacle density (+ horizontal velocity) in front of the robot.

The paper bins a Kinect point cloud into 3 x 7 cells of 1 m x 1 m; we render pybullet's depth and
segmentation buffers (TinyRenderer) from a camera on the robot, unproject every pixel to a 3-D point,
drop the floor, and bin the points in the robot frame: 7 cells forward (0-7 m) x 3 across (-1.5..1.5 m).
Density is the visible surface per cell (sum of r^2 * pixel solid angle, clipped to [0, 1]), which
removes the 1/r^2 fall-off of raw point counts. Velocity is the area-weighted mean of the bodies' true
horizontal velocities in the robot frame (the segmentation mask says which body a point belongs to),
0 where density < 0.01 -- instead of the paper's optical flow, which is noisier.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["DepthGridSensor", "GRID_FORWARD", "GRID_LATERAL"]

GRID_FORWARD, GRID_LATERAL = 7, 3
CELL = 1.0


class DepthGridSensor:
    """Render from ``client`` (a pybullet client) and bin into the grid.

    Args:
        width, height: image size (80 x 40 default: ~86 deg horizontal field of view at aspect 2).
        height_m, pitch_deg: camera height and downward pitch.
        max_range: points farther than this are dropped.
    """

    def __init__(
        self,
        client,
        width: int = 80,
        height: int = 40,
        hfov_deg: float = 86.0,
        height_m: float = 1.0,
        pitch_deg: float = -20.0,
        near: float = 0.05,
        max_range: float = 8.0,
    ) -> None:
        self.p = client
        self.W, self.H = int(width), int(height)
        self.near, self.far = float(near), float(max_range)
        self.cam_h, self.pitch = float(height_m), math.radians(pitch_deg)
        self.tan_x = math.tan(math.radians(hfov_deg) / 2)
        self.tan_y = self.tan_x * self.H / self.W
        vfov = math.degrees(2 * math.atan(self.tan_y))
        self.proj = self.p.computeProjectionMatrixFOV(vfov, self.W / self.H, self.near, self.far)
        # per-pixel ray in the camera frame (x right, y up, looking along -z); TinyRenderer samples depth
        # at the pixel corner, not its centre (with this convention depth matches rays to < 1 mm)
        u = (2 * np.arange(self.W) / self.W - 1) * self.tan_x
        v = (1 - 2 * np.arange(self.H) / self.H) * self.tan_y
        self.ray_x, self.ray_y = np.meshgrid(u, v)  # [H, W]
        # solid angle of a pixel at offset (u, v): du dv / (1 + u^2 + v^2)^(3/2)
        self.omega = (2 * self.tan_x / self.W) * (2 * self.tan_y / self.H) / (1 + self.ray_x**2 + self.ray_y**2) ** 1.5

    def render(self, x: float, y: float, theta: float):
        """Depth (metres along the optical axis) and segmentation, ``[H, W]`` each."""
        c, s = math.cos(theta), math.sin(theta)
        eye = [x, y, self.cam_h]
        fwd = [c * math.cos(self.pitch), s * math.cos(self.pitch), math.sin(self.pitch)]
        target = [eye[0] + fwd[0], eye[1] + fwd[1], eye[2] + fwd[2]]
        view = self.p.computeViewMatrix(eye, target, [0, 0, 1])
        _, _, _, depth, seg = self.p.getCameraImage(
            self.W, self.H, view, self.proj, renderer=self.p.ER_TINY_RENDERER, flags=0
        )
        depth = np.asarray(depth, dtype=np.float64).reshape(self.H, self.W)
        seg = np.asarray(seg, dtype=np.int64).reshape(self.H, self.W)
        z = self.far * self.near / (self.far - (self.far - self.near) * depth)
        return z, seg

    def points(self, x: float, y: float, theta: float, ignore: tuple = ()):
        """Points in the robot frame: forward, lateral (left +), height, plus area and body id, [N] each."""
        z, seg = self.render(x, y, theta)
        # camera frame -> robot frame: the camera looks forward, pitched by `pitch`
        xc, yc, zc = self.ray_x * z, self.ray_y * z, -z
        cp, sp = math.cos(self.pitch), math.sin(self.pitch)
        # explicit rotation: camera axes in robot frame (pitch about the lateral axis)
        # optical axis a = (cp, 0, sp); camera up u = (-sp, 0, cp); camera right r = (0, -1, 0)
        forward = (-zc) * cp + yc * (-sp)
        height = self.cam_h + (-zc) * sp + yc * cp
        lateral = -xc
        rng = np.sqrt(xc**2 + yc**2 + zc**2)
        # drop the floor by its body id (the depth buffer's precision at 7 m lifts it by ~7 cm) and misses
        keep = (seg >= 0) & ~np.isin(seg, list(ignore)) & (height > 0.02) & (rng < self.far * 0.999)
        area = (rng**2 * self.omega)[keep]
        return forward[keep], lateral[keep], height[keep], area, seg[keep]

    def grid(self, x: float, y: float, theta: float, velocities: dict | None = None, ignore: tuple = ()):
        """``density [7, 3]`` and, with ``velocities`` {body id: (vx, vy) in the world}, ``vel [2, 7, 3]``.

        Points up to 5 cm outside the grid's sides are counted in the outer columns: the grid is as wide
        as the hallway, so a centred robot's walls lie exactly on its sides.
        """
        f, l, _, area, body = self.points(x, y, theta, ignore)
        half = GRID_LATERAL * CELL / 2
        i = np.floor(f / CELL).astype(np.int64)
        j = np.floor((np.clip(l, -half, half - 1e-9) + half) / CELL).astype(np.int64)
        ok = (i >= 0) & (i < GRID_FORWARD) & (np.abs(l) <= half + 0.05)
        flat = i[ok] * GRID_LATERAL + j[ok]
        a = area[ok]
        dens = np.bincount(flat, weights=a, minlength=GRID_FORWARD * GRID_LATERAL)
        out = np.clip(dens, 0.0, 1.0).reshape(GRID_FORWARD, GRID_LATERAL)
        if velocities is None:
            return out, None
        c, s = math.cos(theta), math.sin(theta)
        vx = np.zeros(len(flat))
        vy = np.zeros(len(flat))
        for bid, (wx, wy) in velocities.items():  # a handful of moving bodies, not a loop over points
            m = body[ok] == bid
            vx[m], vy[m] = c * wx + s * wy, -s * wx + c * wy  # world -> robot frame
        sx = np.bincount(flat, weights=a * vx, minlength=GRID_FORWARD * GRID_LATERAL)
        sy = np.bincount(flat, weights=a * vy, minlength=GRID_FORWARD * GRID_LATERAL)
        safe = np.where(dens > 1e-12, dens, 1.0)
        vel = np.stack([sx / safe, sy / safe]).reshape(2, GRID_FORWARD, GRID_LATERAL)
        vel[:, out < 0.01] = 0.0
        return out, vel
