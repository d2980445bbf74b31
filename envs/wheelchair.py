"""Wheelchair in a 3 m x 15 m hallway with static obstacles and (variant) an oncoming pedestrian, pybullet.

Specification: ``docs/environments.md``. pybullet runs in DIRECT mode with one client per env; the
robot is a disc moved kinematically as a unicycle (dt = 0.1 s) and collisions are checked analytically
(discs and walls); pybullet renders what the depth sensor sees (``sensor.py``).

- hallway x in [0, 15], y in [-1.5, 1.5]; start x = 1 (y, heading jittered), goal x >= 14 (13 m).
- ``static``: three obstacles (radius 0.25-0.35 m) near x = 4, 7.5, 11, alternately left and right of
  the centre line (offset 0.35-0.75 m), the first side random. Observation: 21 densities.
- ``pedestrian``: one obstacle near x = 6 and a pedestrian walking from x = 14.5 to the robot's start
  (social force, ``pedestrian.py``). Observation: 21 densities + 21 + 21 velocity components.
- action in [0, 1]^2: v = 1.0 m/s * a0, omega = 1.2 rad/s * (2 a1 - 1) (a1 = 0.5 drives straight).
- ``layout_seed``: None (default) draws the obstacles from each episode's seed; an int fixes them (one
  room, as in the paper's lab), while the robot's start and the pedestrian still vary with the seed.
- episode ends on collision, leaving the track, or reaching the goal; truncated after 300 steps. With
  ``cut_clearance > 0`` it also ends (``info["cut"]``) when the clearance falls below it, now or, with
  ``cut_horizon_s > 0``, within that time if the robot held its current (v, omega): the operator
  stopping a run whose collision is imminent (DAgger's training runs in the paper).
- info: collision, out_of_track, success, clearance (to the nearest obstacle, pedestrian or wall), and
  ``oracle_state`` (the true poses the privileged oracle reads), also returned in the observation dict.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .pedestrian import SocialForcePedestrian
from .sensor import GRID_FORWARD, GRID_LATERAL, DepthGridSensor

__all__ = [
    "WheelchairEnv",
    "layout_from_oracle_state",
    "predicted_clearance",
    "trajectory_clearance",
    "ORACLE_STATE_DIM",
    "HALF_WIDTH",
    "LENGTH",
    "GOAL_X",
    "ROBOT_RADIUS",
    "V_MAX",
    "W_MAX",
    "DT",
    "unpack_oracle_state",
]

LENGTH, HALF_WIDTH = 15.0, 1.5
START_X, GOAL_X = 1.0, 14.0
ROBOT_RADIUS, PED_RADIUS = 0.35, 0.25
V_MAX, W_MAX, DT = 1.0, 1.2, 0.1
MAX_OBSTACLES = 3
# oracle_state: robot x, y, theta, v, omega | pedestrian x, y, vx, vy, present | 3 x (obstacle x, y, r)
ORACLE_STATE_DIM = 10 + 3 * MAX_OBSTACLES


def layout_from_oracle_state(s: np.ndarray) -> dict:
    """``reset`` options that rebuild the layout an ``oracle_state`` row was taken in (for figures)."""
    st = unpack_oracle_state(np.asarray(s, np.float64))
    obstacles = [tuple(o) for o in st["obstacles"] if o[2] > 0]
    ped = {"pos": tuple(st["ped"][:2]), "vel": tuple(st["ped"][2:])} if st["ped_on"] > 0.5 else None
    return {"obstacles": obstacles, "robot": tuple(st["robot"]), "pedestrian": ped}


def trajectory_clearance(
    st: dict, x: np.ndarray, y: np.ndarray, t: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Clearances of robot positions ``x, y`` ``[N, *P, T]`` (P: any candidate axes) at step ``t`` ``[T]``
    from the unpacked ``oracle_state`` rows ``st`` (N of them): to the nearest obstacle, to the pedestrian
    (extrapolated at constant velocity, stopped by the walls; inf where there is none) and to the walls,
    each from the robot's edge, ``[N, *P, T]``. Shared by the oracle's planner and the danger checks."""
    lead = (slice(None),) + (None,) * (x.ndim - 1)  # [N] -> [N, 1, ..., 1]
    obs = st["obstacles"]  # [N, M, 3]; padding has radius 0 far away
    ox, oy, r = (obs[lead + (slice(None), k)] for k in range(3))  # [N, 1.., M]
    d_obs = (np.hypot(x[..., None] - ox, y[..., None] - oy) - r).min(-1) - ROBOT_RADIUS
    ped, on = st["ped"], st["ped_on"][lead] > 0.5
    px = ped[lead + (0,)] + ped[lead + (2,)] * t * DT
    py = np.clip(ped[lead + (1,)] + ped[lead + (3,)] * t * DT, PED_RADIUS - HALF_WIDTH, HALF_WIDTH - PED_RADIUS)
    d_ped = np.where(on, np.hypot(x - px, y - py) - PED_RADIUS - ROBOT_RADIUS, np.inf)
    return d_obs, d_ped, HALF_WIDTH - np.abs(y) - ROBOT_RADIUS


def predicted_clearance(
    oracle_state: np.ndarray, v: np.ndarray, w: np.ndarray, steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """Hold (v [N], omega [N]) for ``steps`` env steps from each ``oracle_state`` row [N, 19] (the env's
    own Euler step). Returns the robot's clearance to the nearest obstacle, pedestrian or wall
    (:func:`trajectory_clearance`) [N, steps] and its x [N, steps]. Batched numpy."""
    st = unpack_oracle_state(np.asarray(oracle_state, np.float64))
    v, w = np.asarray(v, np.float64).reshape(-1, 1), np.asarray(w, np.float64).reshape(-1, 1)
    t = np.arange(1, int(steps) + 1)  # [T]
    th = st["robot"][:, 2:3] + w * DT * t
    x = st["robot"][:, 0:1] + np.cumsum(v * np.cos(th) * DT, axis=-1)
    y = st["robot"][:, 1:2] + np.cumsum(v * np.sin(th) * DT, axis=-1)
    d_obs, d_ped, d_wall = trajectory_clearance(st, x, y, t)
    return np.minimum(np.minimum(d_obs, d_ped), d_wall), x


def unpack_oracle_state(s: np.ndarray) -> dict:
    """Split ``[..., ORACLE_STATE_DIM]`` into named parts (numpy views)."""
    return {
        "robot": s[..., 0:3],
        "vel": s[..., 3:5],
        "ped": s[..., 5:9],
        "ped_on": s[..., 9],
        "obstacles": s[..., 10:].reshape(*s.shape[:-1], MAX_OBSTACLES, 3),
    }


@contextlib.contextmanager
def _quiet_c_output():
    """Process-level stdout and stderr (fds 1 and 2) to /dev/null for the block: pybullet prints its
    banners from C, which ``contextlib.redirect_stdout`` cannot catch. ``MMDIL_PYBULLET_VERBOSE=1`` keeps them."""
    if os.environ.get("MMDIL_PYBULLET_VERBOSE") == "1":
        yield
        return
    fds = []
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
            fds.append(stream.fileno())
        except (AttributeError, ValueError, OSError):  # no real fd (a captured stream): nothing to silence
            pass
    saved = [os.dup(fd) for fd in fds]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        yield
    finally:
        for fd, keep in zip(fds, saved):
            os.dup2(keep, fd)
            os.close(keep)
        os.close(devnull)


class WheelchairEnv(gym.Env):
    """The paper's navigation task. ``variant``: ``"static"`` or ``"pedestrian"``.

    Example:
        >>> env = WheelchairEnv("static")
        >>> obs, info = env.reset(seed=0)
        >>> obs["observation"].shape, obs["oracle_state"].shape
        ((21,), (19,))
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        variant: str = "static",
        max_steps: int = 300,
        render_mode: str | None = None,
        camera_width: int = 80,
        camera_height: int = 40,
        cut_clearance: float = 0.0,
        cut_horizon_s: float = 0.0,
        layout_seed: int | None = None,
    ) -> None:
        if variant not in ("static", "pedestrian"):
            raise ValueError(f"variant must be 'static' or 'pedestrian', got {variant!r}")
        if int(max_steps) < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not cut_clearance >= 0:
            raise ValueError(f"cut_clearance must be >= 0, got {cut_clearance!r}")
        if layout_seed is not None and (
            isinstance(layout_seed, bool) or not isinstance(layout_seed, (int, np.integer)) or layout_seed < 0
        ):
            raise ValueError(f"layout_seed must be None or an int >= 0, got {layout_seed!r}")
        self.layout_seed = None if layout_seed is None else int(layout_seed)
        self.variant, self.max_steps, self.render_mode = variant, int(max_steps), render_mode
        if not cut_horizon_s >= 0:
            raise ValueError(f"cut_horizon_s must be >= 0, got {cut_horizon_s!r}")
        self.cut_clearance = float(cut_clearance)
        self.cut_steps = int(round(cut_horizon_s / DT))
        self._camera = (int(camera_width), int(camera_height))
        self.p = None
        self._connect()
        n = GRID_FORWARD * GRID_LATERAL * (3 if variant == "pedestrian" else 1)
        self.obs_dim = n
        self.observation_space = spaces.Dict(
            {
                "observation": spaces.Box(np.full(n, -3.0, np.float32), np.full(n, 3.0, np.float32)),
                "oracle_state": spaces.Box(-np.inf, np.inf, (ORACLE_STATE_DIM,), np.float32),
            }
        )
        if variant == "static":
            self.observation_space["observation"] = spaces.Box(0.0, 1.0, (n,), np.float32)
        self.action_space = spaces.Box(np.zeros(2, np.float32), np.ones(2, np.float32))
        self._bodies: list[int] = []
        self._ready = False

    def _connect(self) -> None:
        """One pybullet client per env (DIRECT mode), so envs in one process do not interfere; made again
        on reset after ``close()`` (collectors may close an env they did not create)."""
        with _quiet_c_output():  # pybullet's C banners ("pybullet build time ...", "argv[0]=")
            import pybullet
            from pybullet_utils.bullet_client import BulletClient

            self.p = BulletClient(connection_mode=pybullet.DIRECT)
        self.sensor = DepthGridSensor(self.p, *self._camera)

    # ------------------------------------------------------------------ world
    def _build(self) -> None:
        if self.p is None:
            self._connect()
        p = self.p
        p.resetSimulation()
        self._bodies = []
        wall = p.createCollisionShape(p.GEOM_BOX, halfExtents=[LENGTH / 2, 0.05, 0.5])
        wall_v = p.createVisualShape(p.GEOM_BOX, halfExtents=[LENGTH / 2, 0.05, 0.5])
        for side in (1, -1):
            p.createMultiBody(0, wall, wall_v, [LENGTH / 2, side * (HALF_WIDTH + 0.05), 0.5])
        end = p.createVisualShape(p.GEOM_BOX, halfExtents=[0.05, HALF_WIDTH, 0.5])
        for x in (-0.05, LENGTH + 0.05):
            p.createMultiBody(0, -1, end, [x, 0, 0.5])
        floor = p.createVisualShape(p.GEOM_BOX, halfExtents=[LENGTH / 2, HALF_WIDTH + 1, 0.01])
        self.floor_id = p.createMultiBody(0, -1, floor, [LENGTH / 2, 0, -0.01])
        self.obstacle_ids = []
        for ox, oy, r in self.obstacles:
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=1.0)
            self.obstacle_ids.append(p.createMultiBody(0, -1, vis, [ox, oy, 0.5]))
        self.ped_id = None
        if self.pedestrian is not None:
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=PED_RADIUS, length=1.7)
            self.ped_id = p.createMultiBody(0, -1, vis, [*self.pedestrian.pos, 0.85])

    def _layout(self) -> None:
        rng = self.np_random if self.layout_seed is None else np.random.default_rng(self.layout_seed)
        side = 1.0 if rng.random() < 0.5 else -1.0
        centres = (4.0, 7.5, 11.0) if self.variant == "static" else (6.0,)
        self.obstacles = []
        for k, cx in enumerate(centres):
            s = side * (-1) ** k
            self.obstacles.append((cx + rng.uniform(-0.5, 0.5), s * rng.uniform(0.35, 0.75), rng.uniform(0.25, 0.35)))
        rng = self.np_random
        self.pedestrian = None
        if self.variant == "pedestrian":
            self.pedestrian = SocialForcePedestrian(
                start=(14.5, rng.uniform(-0.5, 0.5)),
                goal=(0.5, 0.0),
                speed=rng.uniform(0.8, 1.1),
                radius=PED_RADIUS,
                half_width=HALF_WIDTH,
            )

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``options`` can fix the layout (for tests and figures): ``obstacles`` [(x, y, r), ...],
        ``robot`` (x, y, theta), ``pedestrian`` {"pos", "vel", "goal", "speed"} or None."""
        super().reset(seed=seed)
        options = options or {}
        _check_finite_options(options)
        self._layout()
        if "obstacles" in options:
            obstacles = [tuple(map(float, o)) for o in options["obstacles"]]
            if len(obstacles) > MAX_OBSTACLES or any(len(o) != 3 or o[2] <= 0 for o in obstacles):
                raise ValueError(
                    f"options['obstacles'] must be at most {MAX_OBSTACLES} (x, y, r>0), got {options['obstacles']!r}"
                )
            self.obstacles = obstacles
        if "pedestrian" in options:
            ped = options["pedestrian"]
            self.pedestrian = (
                None
                if ped is None
                else SocialForcePedestrian(
                    start=ped["pos"],
                    goal=ped.get("goal", (0.5, 0.0)),
                    speed=ped.get("speed", 1.0),
                    radius=PED_RADIUS,
                    half_width=HALF_WIDTH,
                )
            )
            if ped is not None and "vel" in ped:
                self.pedestrian.vel[:] = ped["vel"]
        self._build()
        rng = self.np_random
        self.x, self.y, self.theta = START_X, rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1)
        if "robot" in options:
            self.x, self.y, self.theta = map(float, options["robot"])
        self.v = self.w = 0.0
        self.t = 0
        self._ready = True
        return self._observe(), self._info()

    # ------------------------------------------------------------------ physics (analytic)
    def _discs(self, with_ped: bool = True) -> np.ndarray:
        d = [list(o) for o in self.obstacles]
        if with_ped and self.pedestrian is not None:
            d.append([*self.pedestrian.pos, PED_RADIUS])
        return np.asarray(d, dtype=np.float64).reshape(-1, 3)

    def clearance(self) -> float:
        """Distance from the robot's edge to the nearest obstacle, pedestrian or wall (negative: overlap)."""
        d = self._discs()
        disc = np.min(np.hypot(d[:, 0] - self.x, d[:, 1] - self.y) - d[:, 2]) if len(d) else np.inf
        wall = HALF_WIDTH - abs(self.y)
        return float(min(disc, wall) - ROBOT_RADIUS)

    def _info(self) -> dict:
        d = self._discs()
        coll = bool(len(d) and np.any(np.hypot(d[:, 0] - self.x, d[:, 1] - self.y) < d[:, 2] + ROBOT_RADIUS))
        out = bool(abs(self.y) + ROBOT_RADIUS > HALF_WIDTH or self.x < 0 or self.x > LENGTH)
        clear = self.clearance()
        soon = clear
        if self.cut_clearance > 0 and self.cut_steps > 0:
            ahead, _ = predicted_clearance(self.oracle_state()[None], self.v, self.w, self.cut_steps)
            soon = min(clear, float(ahead.min()))
        cut = bool(self.cut_clearance > 0 and soon < self.cut_clearance and not coll and not out)
        # numpy values, so torchrl's info-dict reader can put them in the batch
        return {
            "collision": np.array(coll),
            "out_of_track": np.array(out),
            "cut": np.array(cut),
            "success": np.array(bool(self.x >= GOAL_X and not coll and not out)),
            "clearance": np.array(clear, np.float32),
            "pose": np.array([self.x, self.y, self.theta], np.float32),
        }

    def oracle_state(self) -> np.ndarray:
        s = np.zeros(ORACLE_STATE_DIM, np.float32)
        s[0:5] = [self.x, self.y, self.theta, self.v, self.w]
        if self.pedestrian is not None:
            s[5:9] = [*self.pedestrian.pos, *self.pedestrian.vel]
            s[9] = 1.0
        for k, o in enumerate(self.obstacles):
            s[10 + 3 * k : 13 + 3 * k] = o
        for k in range(len(self.obstacles), MAX_OBSTACLES):  # padding: far away, zero radius
            s[10 + 3 * k : 13 + 3 * k] = [-100.0, 0.0, 0.0]
        return s

    def _observe(self) -> dict:
        if self.ped_id is not None:
            self.p.resetBasePositionAndOrientation(self.ped_id, [*self.pedestrian.pos, 0.85], [0, 0, 0, 1])
        vel = {self.ped_id: tuple(self.pedestrian.vel)} if self.ped_id is not None else None
        dens, v = self.sensor.grid(self.x, self.y, self.theta, vel, ignore=(self.floor_id,))
        obs = dens.reshape(-1) if v is None else np.concatenate([dens.reshape(-1), v.reshape(-1)])
        lo, hi = self.observation_space["observation"].low, self.observation_space["observation"].high
        return {"observation": np.clip(obs, lo, hi).astype(np.float32), "oracle_state": self.oracle_state()}

    def _require_open(self) -> None:
        if getattr(self, "p", None) is None:
            raise RuntimeError(
                "this WheelchairEnv was closed (its pybullet client is disconnected); call reset() to reconnect"
            )

    def step(self, action):
        self._require_open()
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be 2 finite numbers in [0, 1], got {action!r}")
        a = np.clip(a, 0.0, 1.0)
        self.v, self.w = V_MAX * a[0], W_MAX * (2 * a[1] - 1)
        x0 = self.x
        self.theta = math.atan2(math.sin(self.theta + self.w * DT), math.cos(self.theta + self.w * DT))
        self.x += self.v * math.cos(self.theta) * DT
        self.y += self.v * math.sin(self.theta) * DT
        if self.pedestrian is not None:
            others = np.vstack([self._discs(with_ped=False), [[self.x, self.y, ROBOT_RADIUS]]])
            self.pedestrian.step(DT, others)
        self.t += 1
        info = self._info()
        terminated = bool(info["collision"] or info["out_of_track"] or info["success"] or info["cut"])
        reward = (self.x - x0) - 10.0 * (info["collision"] or info["out_of_track"]) + 10.0 * info["success"]
        return self._observe(), float(reward), bool(terminated), self.t >= self.max_steps, info

    # ------------------------------------------------------------------ rendering
    def render(
        self,
        path: np.ndarray | None = None,
        interventions: np.ndarray | None = None,
        scale: int = 40,
        pedestrian_path: np.ndarray | None = None,
    ):
        """Top-down RGB image: hallway, obstacles (grey), pedestrian (blue), robot (green), sensor grid."""
        if self.render_mode != "rgb_array" and path is None:
            return None
        H, W = int(2 * HALF_WIDTH * scale), int(LENGTH * scale)
        img = np.full((H, W, 3), 245, np.uint8)
        yy, xx = np.mgrid[0:H, 0:W]
        wx, wy = (xx + 0.5) / scale, HALF_WIDTH - (yy + 0.5) / scale

        def disc(cx, cy, r, color):
            img[(wx - cx) ** 2 + (wy - cy) ** 2 <= r * r] = color

        # sensor grid in the robot frame, shaded by density
        dens = self._observe()["observation"][: GRID_FORWARD * GRID_LATERAL].reshape(GRID_FORWARD, GRID_LATERAL)
        c, s = math.cos(self.theta), math.sin(self.theta)
        f = c * (wx - self.x) + s * (wy - self.y)
        l = -s * (wx - self.x) + c * (wy - self.y)
        i, j = np.floor(f).astype(int), np.floor(l + GRID_LATERAL / 2).astype(int)
        inside = (i >= 0) & (i < GRID_FORWARD) & (j >= 0) & (j < GRID_LATERAL)
        shade = (230 - 150 * dens[i.clip(0, GRID_FORWARD - 1), j.clip(0, GRID_LATERAL - 1)]).astype(np.uint8)
        img[inside] = np.stack([np.full_like(shade, 255), shade, shade], -1)[inside]
        img[inside & ((np.abs(f - np.round(f)) < 0.02) | (np.abs(l + 1.5 - np.round(l + 1.5)) < 0.02))] = (
            200,
            120,
            120,
        )
        img[:, int(GOAL_X * scale)] = (0, 160, 0)
        for ox, oy, r in self.obstacles:
            disc(ox, oy, r, (90, 90, 90))
        if self.pedestrian is not None:
            disc(*self.pedestrian.pos, PED_RADIUS, (40, 80, 220))
        if pedestrian_path is not None:
            for px, py in np.asarray(pedestrian_path)[::2]:
                disc(px, py, 0.04, (120, 150, 240))
        if path is not None:
            path = np.asarray(path)
            red = np.zeros(len(path), bool) if interventions is None else np.asarray(interventions, bool)
            for (px, py), r in zip(path, red):
                disc(px, py, 0.05, (220, 30, 30) if r else (30, 30, 30))
        disc(self.x, self.y, ROBOT_RADIUS, (40, 170, 60))
        disc(self.x + 0.25 * c, self.y + 0.25 * s, 0.08, (0, 60, 0))
        return img

    def close(self) -> None:
        if getattr(self, "p", None) is not None:
            try:
                self.p.disconnect()
            except Exception:  # noqa: BLE001  (already disconnected)
                pass
            self.p = None


def _check_finite_options(options: dict) -> None:
    """NaN or infinite poses in ``reset`` options would silently poison the physics: refuse them."""

    def numbers(name, value):
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"options[{name!r}] must be numbers, got {value!r}") from e
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"options[{name!r}] must be finite, got {value!r}")

    for key in ("obstacles", "robot"):
        if key in options:
            numbers(key, options[key])
    ped = options.get("pedestrian")
    if isinstance(ped, dict):
        for k, v in ped.items():
            numbers(f"pedestrian.{k}", v)
