import math

import numpy as np
import pytest

from mmdil_envs import ImminentDanger, WheelchairEnv, navigation_oracle
from mmdil_envs.wheelchair import HALF_WIDTH, ROBOT_RADIUS, layout_from_oracle_state


@pytest.fixture(scope="module")
def static_env():
    env = WheelchairEnv("static")
    yield env
    env.close()


@pytest.fixture(scope="module")
def ped_env():
    env = WheelchairEnv("pedestrian")
    yield env
    env.close()


def grid(obs, channel=0):
    return obs["observation"][21 * channel : 21 * (channel + 1)].reshape(7, 3)


def test_shapes_and_bounds(static_env, ped_env):
    for env, n in ((static_env, 21), (ped_env, 63)):
        obs, info = env.reset(seed=1)
        assert obs["observation"].shape == (n,) and obs["oracle_state"].shape == (19,)
        assert env.observation_space.contains(obs)
        for _ in range(20):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
            if term:
                break
        assert {"collision", "out_of_track", "success", "clearance"} <= set(info)
        assert (grid(obs) >= 0).all() and (grid(obs) <= 1).all()


def test_grid_sees_an_obstacle_in_its_cell(static_env):
    base = dict(robot=(2.0, 0.0, 0.0), pedestrian=None)
    empty = grid(static_env.reset(seed=0, options={**base, "obstacles": []})[0])
    # a 0.3 m pillar 3.5 m ahead on the centre line: its front face is 3.2 m ahead -> row 3, middle column
    seen = grid(static_env.reset(seed=0, options={**base, "obstacles": [(5.5, 0.0, 0.3)]})[0])
    diff = seen - empty
    assert np.unravel_index(diff.argmax(), diff.shape) == (3, 1)
    assert diff[3, 1] > 0.05
    assert np.abs(np.delete(diff.reshape(-1), 3 * 3 + 1)).max() < 0.02  # nothing elsewhere
    # the same pillar 1.2 m to the left lands in the left column (robot frame: left = +lateral = column 2)
    left = grid(static_env.reset(seed=0, options={**base, "obstacles": [(5.5, 1.0, 0.3)]})[0]) - empty
    assert np.unravel_index(left.argmax(), left.shape) == (3, 2)


def test_grid_measures_a_pedestrian_velocity_in_the_robot_frame(ped_env):
    # robot faces +y; the pedestrian 2 m ahead walks towards -x in the world = towards the robot's left
    opts = dict(robot=(7.0, -1.0, math.pi / 2), obstacles=[], pedestrian={"pos": (7.0, 1.0), "vel": (-1.0, 0.0)})
    obs = ped_env.reset(seed=0, options=opts)[0]
    dens, vx, vy = grid(obs, 0), grid(obs, 1), grid(obs, 2)
    cell = (1, 1)  # its near face is 1.75 m ahead, on the centre line; the wall behind it is in row 2
    assert dens[cell] > 0.05
    assert vx[cell] == pytest.approx(0.0, abs=1e-6) and vy[cell] == pytest.approx(1.0, abs=1e-6)
    assert np.all(vx[dens < 0.01] == 0) and np.all(vy[dens < 0.01] == 0)
    # walking away along the robot's heading: forward velocity, no lateral
    opts["pedestrian"] = {"pos": (7.0, 1.0), "vel": (0.0, 0.8)}
    obs = ped_env.reset(seed=0, options=opts)[0]
    assert grid(obs, 1)[cell] == pytest.approx(0.8, abs=1e-6) and grid(obs, 2)[cell] == pytest.approx(0.0, abs=1e-6)


def test_collision_and_out_of_track_on_hand_placed_poses(static_env):
    obstacle = [(5.0, 0.0, 0.3)]
    env = static_env
    env.reset(seed=0, options=dict(obstacles=obstacle, robot=(4.3, 0.0, 0.0), pedestrian=None))
    info = env.step([0.0, 0.5])[4]  # 0.7 m between centres > 0.3 + 0.35: free
    assert not info["collision"] and info["clearance"] == pytest.approx(0.7 - 0.3 - 0.35, abs=1e-6)
    env.reset(seed=0, options=dict(obstacles=obstacle, robot=(4.3, 0.0, 0.0), pedestrian=None))
    _, r, term, _, info = env.step([1.0, 0.5])  # 0.1 m forward: 0.6 < 0.65 -> contact
    assert info["collision"] and term and not info["success"]
    env.reset(seed=0, options=dict(obstacles=[], robot=(3.0, HALF_WIDTH - ROBOT_RADIUS - 0.01, 0.0), pedestrian=None))
    assert not env.step([0.0, 0.5])[4]["out_of_track"]
    env.reset(
        seed=0, options=dict(obstacles=[], robot=(3.0, HALF_WIDTH - ROBOT_RADIUS - 0.01, math.pi / 2), pedestrian=None)
    )
    _, _, term, _, info = env.step([1.0, 0.5])  # 0.1 m towards the wall
    assert info["out_of_track"] and term


def test_same_seed_same_stream_across_clients():
    a, b = WheelchairEnv("pedestrian"), WheelchairEnv("pedestrian")
    oa, ob = a.reset(seed=7)[0], b.reset(seed=7)[0]
    rng = np.random.default_rng(0)
    for _ in range(30):  # interleaved: the two pybullet clients do not share state
        act = rng.uniform(0, 1, 2)
        oa, ob = a.step(act)[0], b.step(act)[0]
        assert np.array_equal(oa["observation"], ob["observation"]) and np.array_equal(
            oa["oracle_state"], ob["oracle_state"]
        )
    a.close()
    b.close()


@pytest.mark.parametrize("variant", ["static", "pedestrian"])
def test_oracle_reaches_the_goal_smoothly(variant):
    env = WheelchairEnv(variant)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        actions = []
        for _ in range(env.max_steps):
            a = navigation_oracle(obs["oracle_state"])
            actions.append(a)
            obs, _, term, trunc, info = env.step(a)
            if term or trunc:
                break
        assert info["success"], (seed, info)
        acts = np.array(actions)
        # no wiggling: the planner's acceleration limits bound every change of command
        assert np.abs(np.diff(acts[:, 0])).max() <= 1.0 * 0.1 / 1.0 + 1e-6  # 1 m/s^2
        assert np.abs(np.diff(acts[:, 1])).max() <= 3.0 * 0.1 / (2 * 1.2) + 1e-6  # 3 rad/s^2
        sign_flips = np.sum(np.diff(np.sign(acts[:, 1] - 0.5)) != 0)
        assert sign_flips <= 12
    env.close()


def test_checks_and_render():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    import mmdil_envs  # noqa: F401

    check_env(gym.make("mmdil/WheelchairStatic-v0").unwrapped, skip_render_check=True)
    check_env_specs(GymEnv("mmdil/WheelchairPedestrian-v0"))
    env = WheelchairEnv("pedestrian", render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (120, 600, 3) and img.dtype == np.uint8
    env.close()


def _state(robot=(3.0, 0.0, 0.0), obstacles=(), ped=None):
    s = np.zeros(19, np.float32)
    s[0:3] = robot
    if ped is not None:
        s[5:9], s[9] = ped, 1.0
    for k in range(3):
        s[10 + 3 * k : 13 + 3 * k] = obstacles[k] if k < len(obstacles) else (-100.0, 0.0, 0.0)
    return s


def test_imminent_danger_on_hand_made_cases():
    danger = ImminentDanger(horizon_s=0.8, margin=0.05)  # 8 steps held
    straight, stop, left = [1.0, 0.5], [0.0, 0.5], [1.0, 1.0]
    # obstacle 1.51 m ahead (edge to edge 1.51 - 0.3 - 0.35 = 0.86 m): 0.8 m of driving leaves 0.06 -> not yet
    s = _state(obstacles=[(4.51, 0.0, 0.3)])
    assert not danger(s[None], np.array([straight]))[0]
    s = _state(obstacles=[(4.4, 0.0, 0.3)])  # 0.75 m gap: 0.8 m of driving closes it
    assert danger(s[None], np.array([straight]))[0] and not danger(s[None], np.array([stop]))[0]
    # towards the left wall at full turn rate vs straight along it
    near_wall = _state(robot=(3.0, HALF_WIDTH - ROBOT_RADIUS - 0.2, 0.0))
    assert danger(near_wall[None], np.array([left]))[0] and not danger(near_wall[None], np.array([straight]))[0]
    # a pedestrian walking at 1 m/s towards a standing robot: 2 m apart (1.4 m edge to edge) -> safe for
    # 0.8 s (0.6 m left), 1.2 m apart -> it arrives
    for gap, expect in ((2.0, False), (1.2, True)):
        s = _state(ped=(3.0 + gap, 0.0, -1.0, 0.0))
        assert bool(danger(s[None], np.array([stop]))[0]) == expect, gap
    # batched, torch in -> torch out, same answers
    import torch

    states = np.stack([_state(obstacles=[(4.51, 0.0, 0.3)]), _state(obstacles=[(4.4, 0.0, 0.3)])])
    out = danger(torch.as_tensor(states), torch.tensor([straight, straight]))
    assert isinstance(out, torch.Tensor) and out.tolist() == [False, True]
    with pytest.raises(ValueError, match="horizon_s"):
        ImminentDanger(horizon_s=0)
    with pytest.raises(ValueError, match="action"):
        danger(states, np.zeros((3, 2)))


def test_cut_when_a_collision_is_imminent():
    obstacle = [(5.0, 0.0, 0.3)]
    now = WheelchairEnv("static", cut_clearance=0.05)
    soon = WheelchairEnv("static", cut_clearance=0.05, cut_horizon_s=0.5)
    for env in (now, soon):
        env.reset(seed=0, options=dict(obstacles=obstacle, robot=(3.8, 0.0, 0.0), pedestrian=None))
    # one step at 1 m/s: 1.1 m between centres, edge gap 0.45 m; holding it 0.5 s more leaves -0.05
    info_now, info_soon = now.step([1.0, 0.5])[4], soon.step([1.0, 0.5])[4]
    assert not info_now["cut"] and info_soon["cut"] and not info_soon["collision"]
    now.close()
    soon.close()


def test_layout_seed_fixes_the_obstacles_only():
    env = WheelchairEnv("pedestrian", layout_seed=3)
    a, b = env.reset(seed=0)[0]["oracle_state"], env.reset(seed=1)[0]["oracle_state"]
    assert np.array_equal(a[10:], b[10:])  # same obstacles
    assert not np.array_equal(a[0:3], b[0:3]) and not np.array_equal(a[5:7], b[5:7])  # start and pedestrian vary
    free = WheelchairEnv("pedestrian")
    assert not np.array_equal(free.reset(seed=0)[0]["oracle_state"][10:], free.reset(seed=1)[0]["oracle_state"][10:])
    # layout_from_oracle_state rebuilds the layout a state was taken in
    free.reset(seed=5)
    for _ in range(10):
        obs = free.step([0.5, 0.5])[0]
    again = free.reset(seed=0, options=layout_from_oracle_state(obs["oracle_state"]))[0]["oracle_state"]
    assert np.allclose(again[10:], obs["oracle_state"][10:]) and np.allclose(again[0:3], obs["oracle_state"][0:3])
    assert np.allclose(again[5:7], obs["oracle_state"][5:7])
    with pytest.raises(ValueError, match="layout_seed"):
        WheelchairEnv("static", layout_seed=-1)
    env.close()
    free.close()


def test_bad_arguments():
    with pytest.raises(ValueError, match="variant"):
        WheelchairEnv("crowd")
    with pytest.raises(ValueError, match="cut_horizon_s"):
        WheelchairEnv("static", cut_horizon_s=-1)
    env = WheelchairEnv("static")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step([np.nan, 0.5])
    with pytest.raises(ValueError, match="obstacles"):
        env.reset(seed=0, options={"obstacles": [(1, 2, 3, 4)]})
    env.close()


@pytest.mark.processes
def test_serial_and_parallel_envs_give_identical_streams():
    import functools

    import torch
    from torchrl.envs import GymEnv, ParallelEnv, SerialEnv

    # "module:id" makes gymnasium import mmdil_envs first, also in ParallelEnv's spawned workers
    make = functools.partial(GymEnv, "mmdil_envs:mmdil/WheelchairPedestrian-v0")

    def policy(td):  # deterministic, depends on the observation: a mismatch anywhere propagates
        td["action"] = torch.stack([torch.full(td.batch_size, 0.8), 0.5 + 0.3 * td["observation"][..., 10].tanh()], -1)
        return td

    outs = []
    for cls in (SerialEnv, ParallelEnv):
        env = cls(2, make)
        env.set_seed(11)
        outs.append(env.rollout(25, policy, break_when_any_done=False))
        env.close()
    serial, parallel = outs
    assert torch.equal(serial["observation"], parallel["observation"])
    assert torch.equal(serial["next", "oracle_state"], parallel["next", "oracle_state"])
    assert not torch.equal(serial["oracle_state"][0], serial["oracle_state"][1])  # the two envs got different seeds


def test_bad_reset_options_and_step_after_close():
    import math

    import pytest

    from mmdil_envs import WheelchairEnv

    env = WheelchairEnv("pedestrian", layout_seed=0)
    for options, name in [
        ({"robot": (1.0, math.nan, 0.0)}, "robot"),
        ({"obstacles": [(3.0, 0.0, math.inf)]}, "obstacles"),
        ({"pedestrian": {"pos": (math.nan, 0.0)}}, "pedestrian.pos"),
        ({"robot": ("a", 0, 0)}, "robot"),
    ]:
        with pytest.raises(ValueError, match=name):
            env.reset(seed=0, options=options)
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.step([0.5, 0.5])
    env.reset(seed=0)  # reconnects
    assert env.step([0.5, 0.5])[0]["observation"].shape == (63,)
    env.close()
