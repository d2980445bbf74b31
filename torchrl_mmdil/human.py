"""A person as the oracle: tele-operation with the keyboard or a gamepad in a pygame window.

Needs the ``[human]`` extra (pygame); ``import torchrl_mmdil`` does not import this module.

- :class:`HumanOracle` is an oracle like any other (a TensorDictModule reading the observation and writing
  the action): give it to ``OracleIntervention``, ``MMDIL``, ``DAgger``, ``HGDAgger`` or
  ``oracle_demonstrations``. Each time it is asked it shows the env's frame, runs one control period
  (``1 / control_hz`` seconds) of input and returns the person's action, inside the action bounds.
- :meth:`HumanOracle.monitor` is a module to place after the gate, ``PolicyChain(env, policy, gate,
  human.monitor())``: it redraws the window at every step, so the person watches the learner drive where the
  gate does not ask ("watching"), and sees "you are driving" where their action was executed.
- Input: :class:`KeyboardInput` (a keymap: keys push continuous axes at a rate limit, released axes return
  to their rest value), :class:`GamepadInput` (joystick axes with a dead zone) or :class:`ScriptedInput`
  (a function of the observation: a scripted "person", for tests and dry runs).
- Keys (always): ``p`` pause / resume, ``s`` stop this run (:class:`OperatorStop`: the loop ends the
  iteration and keeps its labels), ``q`` / ``Esc`` / closing the window quit (:class:`OperatorQuit`, a
  ``KeyboardInterrupt``: with ``train(checkpoint_dir=...)`` the labels given so far are on disk, and
  ``train(..., keep_partial=True)`` resumes with them).
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import Callable

import numpy as np
import torch
from tensordict import NestedKey, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .keys import INTERVENED, LABELLED, LEARNER_ACTION, QUERIED
from .oracle import OperatorStop

__all__ = [
    "HumanOracle",
    "KeyboardInput",
    "GamepadInput",
    "ScriptedInput",
    "OperatorQuit",
    "KEYMAPS",
    "CONTROL_KEYS",
]

#: Default keymaps: key name (pygame's ``key.name``) -> (action axis, direction). Axis values move at
#: ``rate`` x (high - low) per second while a key is held, and back to ``rest`` when none is.
KEYMAPS = {
    # car: [throttle, brake]; up presses the throttle, down the brake; both rest released (0)
    "car": {"keys": {"up": (0, 1.0), "down": (1, 1.0)}, "rest": [0.0, 0.0]},
    # wheelchair: [speed a0, turn a1] in [0, 1]; up/down speed (held where left), left/right turn (a1 = 0.5 straight)
    "wheelchair": {
        "keys": {"up": (0, 1.0), "down": (0, -1.0), "left": (1, 1.0), "right": (1, -1.0)},
        "rest": [None, 0.5],
    },
}
CONTROL_KEYS = {"p": "pause / resume", "s": "stop this run", "q": "quit (labels so far are kept)", "escape": "quit"}


class OperatorQuit(KeyboardInterrupt):
    """The person quit: training stops; with a checkpoint the labels given so far are on disk."""


def _pygame():
    try:
        import pygame
    except ImportError as e:  # pragma: no cover - the [human] extra is installed with [test]
        raise ImportError("the human oracle needs pygame: pip install 'torchrl-mmdil[human]'") from e
    return pygame


def _bounds(low, high, name="action bounds") -> tuple[np.ndarray, np.ndarray]:
    low, high = np.asarray(low, np.float64).reshape(-1), np.asarray(high, np.float64).reshape(-1)
    if low.shape != high.shape or low.size == 0:
        raise ValueError(f"low and high must be the same non-empty shape, got {low.shape} and {high.shape}")
    if not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise ValueError(f"{name} must be finite for a person to steer within them, got low={low}, high={high}")
    if not (high > low).all():
        raise ValueError(f"{name}: high must exceed low on every axis, got low={low}, high={high}")
    return low, high


class KeyboardInput:
    """Keys move continuous axes: while held, an axis moves by ``direction * rate * (high - low)`` per second
    (summed over its held keys), clipped to ``[low, high]``; with none held it returns to its rest value at
    ``return_rate * (high - low)`` per second (rest ``None``: it stays where it was left).

    Args:
        keymap: ``"car"``, ``"wheelchair"`` (:data:`KEYMAPS`) or ``{"keys": {name: (axis, direction)},
            "rest": [value or None per axis]}``; names are pygame key names (``"up"``, ``"a"``, ``"space"``).
        low, high: the action bounds.
    """

    def __init__(self, keymap="car", low=None, high=None, rate: float = 1.0, return_rate: float = 2.0) -> None:
        self.low, self.high = _bounds(low, high)
        if isinstance(keymap, str):
            if keymap not in KEYMAPS:
                raise ValueError(f"keymap must be one of {tuple(KEYMAPS)} or a dict, got {keymap!r}")
            keymap = KEYMAPS[keymap]
        if not isinstance(keymap, dict) or "keys" not in keymap:
            raise ValueError(f"keymap must be a dict with 'keys' (and optionally 'rest'), got {keymap!r}")
        pg = _pygame()
        self.codes = {}
        for name, (axis, direction) in keymap["keys"].items():
            try:
                code = pg.key.key_code(name)
            except ValueError:
                raise ValueError(
                    f"keymap names an unknown key {name!r} (pygame key names: 'up', 'a', 'space', ...)"
                ) from None
            if name in CONTROL_KEYS:
                raise ValueError(f"keymap key {name!r} is a control key ({CONTROL_KEYS[name]})")
            if not (0 <= int(axis) < self.low.size):
                raise ValueError(f"keymap key {name!r} moves axis {axis}, the action has {self.low.size}")
            self.codes[code] = (name, int(axis), float(direction))
        rest = keymap.get("rest") or [None] * self.low.size
        if len(rest) != self.low.size:
            raise ValueError(f"keymap rest has {len(rest)} entries, the action has {self.low.size}")
        self.rest = [None if r is None else float(r) for r in rest]
        for name, v in (("rate", rate), ("return_rate", return_rate)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        self.rate, self.return_rate = float(rate), float(return_rate)
        self.held: set[int] = set()
        self.reset()

    def reset(self) -> None:
        self.axes = np.array([self.low[i] if r is None else r for i, r in enumerate(self.rest)], np.float64)
        self.axes = np.clip(self.axes, self.low, self.high)

    def handle(self, event) -> None:
        pg = _pygame()
        if event.type == pg.KEYDOWN and event.key in self.codes:
            self.held.add(event.key)
        elif event.type == pg.KEYUP:
            self.held.discard(event.key)

    def advance(self, dt: float, observation=None) -> np.ndarray:
        span = self.high - self.low
        push = np.zeros_like(self.axes)
        for code in self.held:
            _, axis, direction = self.codes[code]
            push[axis] += direction
        moved = self.axes + push * self.rate * span * dt
        for i, r in enumerate(self.rest):
            if push[i] == 0 and r is not None:  # released: back to rest, no overshoot
                step = self.return_rate * span[i] * dt
                moved[i] = r if abs(self.axes[i] - r) <= step else self.axes[i] - math.copysign(step, self.axes[i] - r)
        self.axes = np.clip(moved, self.low, self.high)
        return self.axes.copy()

    def describe(self) -> list[str]:
        return [f"{name}: axis {axis} {'+' if d > 0 else '-'}" for name, axis, d in self.codes.values()]


class GamepadInput:
    """Joystick axes -> action: axis value ``x`` in [-1, 1], zero inside ``dead_zone``, rescaled outside it
    so the full range stays reachable, mapped linearly to ``[low, high]`` (-1 -> low, +1 -> high; ``invert``
    flips an axis). ``axes[i]`` is the joystick axis that drives action axis i.

    ``joystick``: a pygame joystick (or anything with ``get_axis(i)``); default: the first one found. With
    no joystick present a ``RuntimeError`` says how to use the keyboard instead.
    """

    def __init__(self, low=None, high=None, axes=(1, 0), invert=(), dead_zone: float = 0.1, joystick=None) -> None:
        self.low, self.high = _bounds(low, high)
        if len(axes) != self.low.size:
            raise ValueError(f"axes maps {len(axes)} joystick axes, the action has {self.low.size}")
        if not (0 <= dead_zone < 1):
            raise ValueError(f"dead_zone must be in [0, 1), got {dead_zone!r}")
        self.axes_map, self.invert, self.dead_zone = [int(a) for a in axes], set(invert), float(dead_zone)
        if joystick is None:
            pg = _pygame()
            pg.joystick.init()
            if pg.joystick.get_count() == 0:
                raise RuntimeError(
                    "no joystick found: plug one in, or use the keyboard: "
                    "HumanOracle(..., input='keyboard') (recipes: human.input=keyboard)"
                )
            joystick = pg.joystick.Joystick(0)
        self.joystick = joystick

    def reset(self) -> None:
        pass

    def handle(self, event) -> None:
        pass

    def value(self, x: float) -> float:
        x = float(np.clip(x, -1.0, 1.0))
        if abs(x) <= self.dead_zone:
            return 0.0
        return math.copysign((abs(x) - self.dead_zone) / (1.0 - self.dead_zone), x)

    def advance(self, dt: float, observation=None) -> np.ndarray:
        out = np.empty(self.low.size)
        for i, a in enumerate(self.axes_map):
            x = self.value(self.joystick.get_axis(a)) * (-1.0 if i in self.invert else 1.0)
            out[i] = self.low[i] + (x + 1.0) / 2.0 * (self.high[i] - self.low[i])
        return out

    def describe(self) -> list[str]:
        return [f"stick axis {a} -> action axis {i}" for i, a in enumerate(self.axes_map)]


class ScriptedInput:
    """A scripted "person": ``fn(observation [d]) -> action [k]`` (e.g. the env's scripted oracle), clipped to
    the bounds. For tests and dry runs of a tele-operation set-up: everything else (window, keys, pacing) is
    the real one."""

    def __init__(self, fn: Callable, low=None, high=None) -> None:
        if not callable(fn):
            raise ValueError(f"fn must be a callable observation -> action, got {fn!r}")
        self.fn = fn
        self.low, self.high = _bounds(low, high)

    def reset(self) -> None:
        pass

    def handle(self, event) -> None:
        pass

    def advance(self, dt: float, observation=None) -> np.ndarray:
        a = np.asarray(self.fn(np.asarray(observation, np.float32)), np.float64).reshape(-1)
        return np.clip(a, self.low, self.high)

    def describe(self) -> list[str]:
        return [f"scripted: {getattr(self.fn, '__name__', type(self.fn).__name__)}"]


class HumanOracle(TensorDictModuleBase):
    """A person as the oracle (see the module docstring for the window, the keys and the monitor).

    Args:
        low, high: the action bounds (finite); or pass ``action_spec`` (a torchrl ``Bounded`` spec).
        render: ``() -> uint8 [H, W, 3]``, the env's current frame (e.g. ``gym_env.render`` with
            ``render_mode="rgb_array"``); None shows no frame.
        input: ``"keyboard"`` (with ``keymap``), ``"gamepad"`` or an input object (``KeyboardInput``,
            ``GamepadInput``, ``ScriptedInput``).
        keymap: for the keyboard: ``"car"``, ``"wheelchair"`` or a dict (:class:`KeyboardInput`).
        control_hz: control rate (car 10 Hz; the wheelchair's ``1 / dt``); one query runs one period.
        realtime: pace queries and watched steps at ``control_hz`` (False: as fast as possible, for tests).
        events: ``() -> list`` of pygame events (default ``pygame.event.get``); tests inject scripted ones.
        cue: an audible cue (terminal bell) when the gate asks after watching (``alpha > 0``).
        size: the window size in pixels.
    """

    def __init__(
        self,
        low=None,
        high=None,
        *,
        action_spec=None,
        render: Callable | None = None,
        input="keyboard",
        keymap="car",
        control_hz: float = 10.0,
        realtime: bool = True,
        events: Callable | None = None,
        cue: bool = False,
        size: tuple[int, int] = (800, 480),
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        title: str = "torchrl-mmdil: tele-operation",
    ) -> None:
        super().__init__()
        if action_spec is not None:
            low, high = action_spec.space.low, action_spec.space.high
            low, high = (np.asarray(x.cpu() if isinstance(x, torch.Tensor) else x) for x in (low, high))
        self.low, self.high = _bounds(low, high)
        if render is not None and not callable(render):
            raise ValueError(f"render must be None or a callable () -> uint8 [H, W, 3], got {render!r}")
        if not (math.isfinite(control_hz) and control_hz > 0):
            raise ValueError(f"control_hz must be a positive number, got {control_hz!r}")
        if isinstance(input, str):
            if input == "keyboard":
                if events is None:  # key presses from the real window (injected events need none)
                    _check_keys_can_arrive()
                input = KeyboardInput(keymap, self.low, self.high)
            elif input == "gamepad":
                input = GamepadInput(self.low, self.high)
            else:
                raise ValueError(f"input must be 'keyboard', 'gamepad' or an input object, got {input!r}")
        if not all(hasattr(input, m) for m in ("advance", "handle", "reset")):
            raise ValueError(f"input must have advance(dt, observation), handle(event) and reset(), got {input!r}")
        self.input, self.render_fn = input, render
        self.control_hz, self.realtime, self.cue = float(control_hz), bool(realtime), bool(cue)
        self.size, self.title = (int(size[0]), int(size[1])), title
        self.observation_key, self.action_key = observation_key, action_key
        self.in_keys, self.out_keys = [observation_key], [action_key]
        self._events = events
        self._screen = None
        self.paused = False
        self.steps, self.labels, self.queries = 0, 0, 0
        self.iteration = None  # shown in the window; the loops set it (start_iteration)
        self.status = "waiting"
        self._watching = False
        self.last = {"person": None, "learner": None}

    # ------------------------------------------------------------------ window

    def fingerprint(self) -> dict:
        """What a checkpoint records of this oracle (``torchrl_mmdil.modules.identity``): its settings, not its
        counters, window state or input device (a person may go on with a gamepad). Who is at the keys cannot be
        recorded."""
        return {
            "low": self.low.tolist(),
            "high": self.high.tolist(),
            "control_hz": self.control_hz,
            "observation_key": str(self.observation_key),
            "action_key": str(self.action_key),
        }

    def _open(self):
        pg = _pygame()
        if self._screen is None:
            pg.display.init()
            pg.font.init()
            self._screen = pg.display.set_mode(self.size)
            pg.display.set_caption(self.title)
            self._font = pg.font.Font(None, 24)
        return pg

    def close(self) -> None:
        if self._screen is not None:
            _pygame().display.quit()
            self._screen = None

    def frame(self) -> np.ndarray | None:
        if self.render_fn is None:
            return None
        img = self.render_fn()
        img = np.asarray(img)
        if img.ndim != 3 or img.shape[-1] != 3 or img.dtype != np.uint8:
            raise ValueError(f"render must return a uint8 array [H, W, 3], got {img.dtype} {img.shape}")
        return img

    def draw(self, observation=None) -> None:
        pg = self._open()
        screen = self._screen
        screen.fill((30, 30, 34))
        W, H = self.size
        img = self.frame()
        top = 0
        if img is not None:  # the env's frame, scaled to the window's width (aspect kept) in the top part
            surf = pg.surfarray.make_surface(np.ascontiguousarray(img.transpose(1, 0, 2)))
            scale = min(W / img.shape[1], (H - 170) / img.shape[0])
            surf = pg.transform.smoothscale(
                surf, (max(1, int(img.shape[1] * scale)), max(1, int(img.shape[0] * scale)))
            )
            screen.blit(surf, ((W - surf.get_width()) // 2, 0))
            top = surf.get_height()
        status = "paused (p resumes)" if self.paused else self.status
        colour = {"you are driving": (240, 120, 60), "watching": (120, 200, 120), "asked": (240, 170, 60)}.get(
            status, (230, 210, 80)
        )
        lines = [
            (status.upper(), colour),
            (
                f"step {self.steps}   iteration {self.iteration if self.iteration is not None else '-'}   "
                f"labels {self.labels}   queries {self.queries}",
                (220, 220, 220),
            ),
            ("p pause   s stop this run   q quit   |   " + "   ".join(self.input.describe()), (160, 160, 170)),
        ]
        y = top + 8
        for text, c in lines:
            screen.blit(self._font.render(text, True, c), (12, y))
            y += 24
        # the person's action and the learner's proposal, side by side, per axis
        for i in range(self.low.size):
            for j, (who, c) in enumerate((("person", (240, 120, 60)), ("learner", (90, 150, 230)))):
                v = self.last[who]
                if v is None:
                    continue
                frac = (float(v[i]) - self.low[i]) / (self.high[i] - self.low[i])
                x0, yb = 12 + i * (W // max(1, self.low.size)), y + 6 + j * 22
                width = W // max(1, self.low.size) - 90
                pg.draw.rect(screen, (70, 70, 76), (x0 + 70, yb, width, 16))
                pg.draw.rect(screen, c, (x0 + 70, yb, int(width * min(max(frac, 0.0), 1.0)), 16))
                screen.blit(self._font.render(f"{who[0]}{i}", True, c), (x0, yb))
        pg.display.flip()

    def screenshot(self, path: str) -> None:
        """Save the window as a PNG."""
        pg = self._open()
        pg.image.save(self._screen, str(path))

    # ------------------------------------------------------------------ input
    def _poll(self) -> None:
        pg = self._open()
        for event in self._events() if self._events is not None else pg.event.get():
            if event.type == pg.QUIT:
                raise OperatorQuit("the window was closed")
            if event.type == pg.KEYDOWN:
                name = pg.key.name(event.key)
                if name in ("q", "escape"):
                    raise OperatorQuit(f"the operator pressed {name!r}")
                if name == "s":
                    raise OperatorStop("the operator stopped this run")
                if name == "p":
                    self.paused = not self.paused
                    continue
            self.input.handle(event)

    def _period(self, observation, driving: bool) -> np.ndarray | None:
        """One control period: poll events (waiting out a pause), then advance the input by 1 / control_hz."""
        dt = 1.0 / self.control_hz
        start = time.perf_counter()
        self._poll()
        while self.paused:
            self.draw(observation)
            if self.realtime:
                time.sleep(0.05)
            self._poll()
        action = self.input.advance(dt, observation) if driving else None
        if self.realtime:
            time.sleep(max(0.0, dt - (time.perf_counter() - start)))
        return action

    # ------------------------------------------------------------------ oracle
    def start_iteration(self, i: int) -> None:
        """Called by the loops before iteration ``i`` (``oracle.start_iteration``): the window shows it."""
        self.iteration = int(i)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.observation_key)
        flat = obs.reshape(-1, obs.shape[-1])
        learner = tensordict.get(LEARNER_ACTION, None)
        rows = []
        if self._watching and self.cue:  # the gate asks after watching: wake the person up
            sys.stdout.write("\a")
            sys.stdout.flush()
        for n in range(flat.shape[0]):  # one person: the rows of a batched env are asked one after another
            # behind a gate the person is asked (the gate decides whether their action is executed); alone
            # (a demonstration, teleop) they drive every step and every answer is a label
            self.status = "asked" if learner is not None else "you are driving"
            if learner is None:
                self.steps, self.labels = self.steps + 1, self.labels + 1
            self.last["learner"] = None if learner is None else learner.reshape(-1, learner.shape[-1])[n].tolist()
            self.queries += 1
            self.draw(flat[n])
            a = self._period(flat[n].cpu().numpy(), driving=True)
            self.last["person"] = a
            rows.append(a)
        action = torch.as_tensor(np.stack(rows) if rows else np.zeros((0, self.low.size)), dtype=torch.float32)
        return tensordict.set(self.action_key, action.reshape(*obs.shape[:-1], self.low.size).to(obs.device))

    def monitor(self) -> "HumanMonitor":
        """The module to place after the gate: the window at every step (see the module docstring)."""
        return HumanMonitor(self)


class HumanMonitor(TensorDictModuleBase):
    """Placed after the gate: redraws the person's window at every step with what the gate decided
    ("watching" where it did not ask, "you are driving" where the person's action was executed), counts
    the labels, and paces watched steps at the control rate. Writes nothing."""

    def __init__(self, oracle: HumanOracle) -> None:
        super().__init__()
        self.oracle = oracle
        self.in_keys = [oracle.observation_key, oracle.action_key, QUERIED, INTERVENED, LABELLED, LEARNER_ACTION]
        self.out_keys = []

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        h = self.oracle
        if tensordict.get(QUERIED, None) is None:  # no gate ran before it: nothing to show
            return tensordict
        queried, intervened = tensordict.get(QUERIED).reshape(-1), tensordict.get(INTERVENED).reshape(-1)
        h.steps += queried.numel()
        h.labels += int(tensordict.get(LABELLED).sum())
        h.last["learner"] = tensordict.get(LEARNER_ACTION).reshape(queried.numel(), -1)[-1].tolist()
        h.status = "you are driving" if bool(intervened.any()) else "watching"
        h._watching = not bool(queried.any())
        obs = tensordict.get(h.observation_key)
        h.draw(obs.reshape(-1, obs.shape[-1])[-1])
        if not bool(queried.any()):  # watched step: the person sees it at the control rate
            h._period(None, driving=False)
        return tensordict


def _check_keys_can_arrive() -> None:
    """Keyboard input needs a window that can get key presses: refused under SDL's dummy video driver or,
    on Linux, with no display at all (every action would be the rest action, silently)."""
    driver = os.environ.get("SDL_VIDEODRIVER", "")
    no_display = sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )
    if driver == "dummy" or (no_display and driver not in ("kmsdrm", "fbcon", "directfb")):
        why = "SDL_VIDEODRIVER=dummy" if driver == "dummy" else "no DISPLAY or WAYLAND_DISPLAY is set"
        raise RuntimeError(
            f"keyboard input cannot receive a key here ({why}): run where a window can open, or "
            "choose another input: HumanOracle(input='gamepad' | a scripted input) "
            "(recipes: human.input=gamepad | human.input=scripted)"
        )


def headless() -> None:
    """Use SDL's dummy video driver (no display needed: CI, tests); call before the first window opens."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
