"""The human oracle, headless: SDL's dummy video driver and scripted events or a scripted "person"."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pygame  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs import GymEnv  # noqa: E402

import mmdil_envs  # noqa: E402
from mmdil_envs.car_pedal import MAX_BRAKE, MAX_THROTTLE  # noqa: E402
from torchrl_mmdil import MMDIL, DAgger, DecisionTreeLearner, OracleIntervention  # noqa: E402
from torchrl_mmdil.human import GamepadInput, HumanOracle, KeyboardInput, OperatorQuit, ScriptedInput  # noqa: E402
from torchrl_mmdil.oracle import OperatorStop  # noqa: E402

CAR_LOW, CAR_HIGH = [0.0, 0.0], [MAX_THROTTLE, MAX_BRAKE]


def key(name, down=True):
    return pygame.event.Event(pygame.KEYDOWN if down else pygame.KEYUP, key=pygame.key.key_code(name))


class Script:
    """The events of successive polls (one poll per control period); empty once used up."""

    def __init__(self, *polls):
        self.polls = list(polls)

    def __call__(self):
        return self.polls.pop(0) if self.polls else []


def ask(oracle, n=1, obs=None):
    td = TensorDict(observation=torch.zeros(n, 4) if obs is None else obs, batch_size=[n])
    return oracle(td)["action"]


def test_car_keymap_rates_bounds_and_return_to_rest():
    pygame.init()
    # up held for 3 periods of 0.1 s at rate 1 (x range 0.4 per s): throttle 0.04, 0.08, 0.12; released:
    # back to 0 at 2 x 0.4 per s = 0.08 per period -> 0.04, 0.0
    h = HumanOracle(
        CAR_LOW, CAR_HIGH, keymap="car", realtime=False, events=Script([key("up")], [], [], [key("up", False)], [])
    )
    got = [ask(h)[0].tolist() for _ in range(5)]
    np.testing.assert_allclose([g[0] for g in got], [0.04, 0.08, 0.12, 0.04, 0.0], atol=1e-6)
    assert all(g[1] == 0.0 for g in got)
    # held long: clipped at the bound
    h = HumanOracle(CAR_LOW, CAR_HIGH, keymap="car", realtime=False, events=Script([key("down")]))
    out = [ask(h)[0, 1].item() for _ in range(15)]
    assert max(out) == pytest.approx(1.0) and out[-1] == pytest.approx(1.0) and out[8] == pytest.approx(0.9)


def test_wheelchair_keymap_turns_and_recentres():
    pygame.init()
    h = HumanOracle(
        [0, 0],
        [1, 1],
        keymap="wheelchair",
        realtime=False,
        events=Script([key("up"), key("left")], [key("up", False)], [key("left", False)], []),
    )
    a = [ask(h)[0].tolist() for _ in range(4)]
    # speed rests where left (no rest value): 0 -> 0.1 then held; turn from 0.5: 0.6, 0.7, then back 0.5 (rate 2)
    np.testing.assert_allclose(a, [[0.1, 0.6], [0.1, 0.7], [0.1, 0.5], [0.1, 0.5]], atol=1e-6)


class FakeStick:
    def __init__(self, values):
        self.values = values

    def get_axis(self, i):
        return self.values[i]


def test_gamepad_dead_zone_and_mapping():
    g = GamepadInput([0, 0], [1, 1], axes=(1, 0), dead_zone=0.2, joystick=FakeStick([0.1, 0.6]))
    # action axis 0 <- stick axis 1 (0.6: (0.6 - 0.2) / 0.8 = 0.5 -> 0.75); axis 1 <- stick 0 (0.1: dead -> 0.5)
    np.testing.assert_allclose(g.advance(0.1), [0.75, 0.5])
    g.joystick = FakeStick([-1.0, 1.0])
    np.testing.assert_allclose(g.advance(0.1), [1.0, 0.0])


def test_pause_stop_and_quit():
    pygame.init()
    # paused for two polls: the action does not move meanwhile, and it resumes where it was
    h = HumanOracle(CAR_LOW, CAR_HIGH, realtime=False, events=Script([key("up")], [key("p")], [], [key("p")]))
    first = ask(h)[0, 0].item()
    second = ask(h)[0, 0].item()
    assert first == pytest.approx(0.04) and second == pytest.approx(0.08) and not h.paused
    with pytest.raises(OperatorStop):
        ask(HumanOracle(CAR_LOW, CAR_HIGH, realtime=False, events=Script([key("s")])))
    with pytest.raises(OperatorQuit):
        ask(HumanOracle(CAR_LOW, CAR_HIGH, realtime=False, events=Script([key("q")])))
    with pytest.raises(KeyboardInterrupt):  # a quit is an interrupt: train() adds where the labels are
        ask(HumanOracle(CAR_LOW, CAR_HIGH, realtime=False, events=Script([pygame.event.Event(pygame.QUIT)])))


def test_bad_input():
    with pytest.raises(ValueError, match="unknown key 'warp'"):
        KeyboardInput({"keys": {"warp": (0, 1.0)}}, CAR_LOW, CAR_HIGH)
    with pytest.raises(ValueError, match="finite"):
        HumanOracle([0, -np.inf], [1, np.inf])
    spec = GymEnv("Pendulum-v1").action_spec
    assert (
        HumanOracle(
            action_spec=spec, keymap={"keys": {"left": (0, -1.0), "right": (0, 1.0)}}, realtime=False, events=Script()
        ).high[0]
        == 2.0
    )
    h = HumanOracle(CAR_LOW, CAR_HIGH, render=lambda: np.zeros((10, 10), np.uint8), realtime=False, events=Script())
    with pytest.raises(ValueError, match="render must return"):
        ask(h)
    with pytest.raises(RuntimeError, match="keyboard"):  # no joystick in CI
        HumanOracle(CAR_LOW, CAR_HIGH, input="gamepad")
    # keyboard input where no key can arrive (SDL's dummy driver: CI) would drive the rest action silently
    with pytest.raises(RuntimeError, match="cannot receive a key.*human.input=scripted"):
        HumanOracle(CAR_LOW, CAR_HIGH, input="keyboard")


def car_env():
    return GymEnv("mmdil/CarPedal-v0", render_mode="rgb_array")


def test_mmdil_iteration_with_a_scripted_person_on_the_car():
    env = car_env()
    h = HumanOracle(
        CAR_LOW,
        CAR_HIGH,
        render=env._env.render,
        realtime=False,
        input=ScriptedInput(mmdil_envs.car_oracle, CAR_LOW, CAR_HIGH),
    )
    algo = MMDIL(
        env,
        h,
        DecisionTreeLearner(max_depth=3),
        alpha=0.0,
        gamma=0.05,
        frames_per_iteration=40,
        progress=False,
        variant="paper",
        monitor=h.monitor(),  # the window at every step, after the gate
    )
    records = algo.train(1)
    assert h.steps == 40 + 40 and h.iteration == 1  # 40 driven (D*), 40 watched by the monitor
    batch = records[1].rollout
    q = batch["mmdil", "queried"]
    assert q.all() and h.queries == 40 + 40  # the demonstration and the iteration: every step asked at alpha = 0
    # the labels are the scripted person's actions at the queried steps
    want = torch.as_tensor(
        np.clip(mmdil_envs.car_oracle(batch["observation"].numpy()), CAR_LOW, CAR_HIGH), dtype=torch.float32
    )
    torch.testing.assert_close(batch["mmdil", "oracle_action"], want)
    assert records[1].labels == int(batch["mmdil", "intervened"].sum())


def test_wheelchair_session_with_the_monitor_and_a_screenshot(tmp_path):
    from tensordict.nn import TensorDictSequential

    from torchrl_mmdil.collection import collect

    env = GymEnv("mmdil/WheelchairStatic-v0", render_mode="rgb_array")
    oracle = lambda obs: np.full((2,), 0.5)  # noqa: E731  straight ahead at half speed
    h = HumanOracle(
        [0, 0],
        [1, 1],
        render=env._env.render,
        keymap="wheelchair",
        realtime=False,
        input=ScriptedInput(oracle, [0, 0], [1, 1]),
        control_hz=10,
    )
    learner = DecisionTreeLearner(max_depth=2).fit(
        torch.zeros(4, env.observation_spec["observation"].shape[-1]), torch.full((4, 2), 0.5)
    )
    gate = OracleIntervention(h, alpha=0.0, gamma=0.1)
    collect(env, TensorDictSequential(learner, gate, h.monitor()), 5, seed=0)
    assert h.steps == 5 and h.queries == 5 and h.status == "watching"  # the learner agreed: never took over
    shot = tmp_path / "teleop.png"
    h.screenshot(shot)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    h.close()


def test_quit_keeps_the_labels_given_so_far(tmp_path):
    pygame.init()
    env = car_env()

    class QuitAfter(ScriptedInput):  # drives like the oracle, then quits at its 60th answer
        n = 0

        def advance(self, dt, observation=None):
            QuitAfter.n += 1
            if QuitAfter.n == 60:
                raise OperatorQuit("scripted quit")
            return super().advance(dt, observation)

    h = HumanOracle(CAR_LOW, CAR_HIGH, realtime=False, input=QuitAfter(mmdil_envs.car_oracle, CAR_LOW, CAR_HIGH))
    kw = dict(frames_per_iteration=40, progress=False, seed=3)
    with pytest.raises(OperatorQuit) as e:
        DAgger(env, h, DecisionTreeLearner(max_depth=3), **kw).train(2, checkpoint_dir=tmp_path / "ck")
    assert "keep_partial" in "".join(getattr(e.value, "__notes__", []))
    # 40 demonstration labels committed, then 19 labels of iteration 1 on disk: resumed (a person again, at the same
    # window settings), they become its data; the scripted oracle is another oracle, refused
    with pytest.raises(ValueError, match='oracle: checkpoint "HumanOracle'):
        DAgger(car_env(), mmdil_envs.car_oracle, DecisionTreeLearner(max_depth=3), **kw).train(
            1, checkpoint_dir=tmp_path / "ck", keep_partial=True
        )
    again = HumanOracle(
        CAR_LOW, CAR_HIGH, realtime=False, input=ScriptedInput(mmdil_envs.car_oracle, CAR_LOW, CAR_HIGH)
    )
    records = DAgger(car_env(), again, DecisionTreeLearner(max_depth=3), **kw).train(
        1, checkpoint_dir=tmp_path / "ck", keep_partial=True
    )
    assert [r.labels for r in records] == [40, 19] and records[1].partial


def test_stop_this_run_ends_the_iteration_and_keeps_its_labels():
    env = car_env()

    class StopAt(ScriptedInput):
        n = 0

        def advance(self, dt, observation=None):
            StopAt.n += 1
            if StopAt.n == 50:  # 40 demonstration answers, then 9 in iteration 1, then "stop this run"
                raise OperatorStop("scripted stop")
            return super().advance(dt, observation)

    h = HumanOracle(CAR_LOW, CAR_HIGH, realtime=False, input=StopAt(mmdil_envs.car_oracle, CAR_LOW, CAR_HIGH))
    records = DAgger(env, h, DecisionTreeLearner(max_depth=3), frames_per_iteration=40, progress=False).train(2)
    assert [r.labels for r in records] == [40, 9, 40] and records[1].partial and not records[2].partial


def test_the_wheelchair_window_draws_the_path_so_far():
    from mmdil_recipes.wiring import _live_render

    env = gym.make("mmdil/WheelchairStatic-v0", render_mode="rgb_array")
    env.reset(seed=0)
    render = _live_render(env)
    render()
    for _ in range(15):
        env.step(np.array([1.0, 0.5]))
        frame = render()
    plain = env.unwrapped.render()
    dark = lambda img: int((img.sum(-1) < 100).sum())  # noqa: E731  the path's dark discs (and the robot's nose)
    assert dark(frame) > dark(plain) + 50  # the same state, with the path driven to it
    env.reset(seed=1)  # a new run: the path starts again
    assert dark(render()) < dark(frame)
    env.close()


def test_a_monitor_is_refused_where_it_cannot_run_before_anything_is_driven():
    from torchrl_mmdil import BC

    car = lambda: GymEnv("mmdil/CarPedal-v0")  # noqa: E731
    h = HumanOracle(CAR_LOW, CAR_HIGH, keymap="car", realtime=False, events=Script([]))
    with pytest.raises(ValueError, match="workers=1"):  # the window runs in this process
        MMDIL(
            car,
            h,
            DecisionTreeLearner(),
            alpha=0.0,
            gamma=0.05,
            frames_per_iteration=20,
            workers=2,
            monitor=h.monitor(),
        )
    with pytest.raises(ValueError, match="BC has the oracle drive every step"):
        BC(car(), h, DecisionTreeLearner(), frames_per_iteration=20, monitor=h.monitor())


def test_monitor_must_be_a_module():
    with pytest.raises(ValueError, match="monitor"):
        MMDIL(
            GymEnv("mmdil/CarPedal-v0"),
            mmdil_envs.car_oracle,
            DecisionTreeLearner(),
            alpha=0.0,
            gamma=0.05,
            frames_per_iteration=20,
            monitor=lambda td: td,
        )
