"""benchmarks/label_quality.py's measures on hand-made data: the labels set against the expert's own path."""

import math
import sys
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from label_quality import on_path  # noqa: E402


def test_on_path_hand_worked():
    # the expert's path: 4 states, the last 2 in the second half of their episode; component 2 never moves on it
    xp = torch.tensor([[0.0, 0.0, 5.0], [2.0, 0.0, 5.0], [0.0, 2.0, 5.0], [2.0, 2.0, 5.0]], dtype=torch.float64)
    path = {
        "observation": xp,
        "action": torch.tensor([[1.0], [1.0], [0.0], [2.0]]),
        "late": torch.tensor([False, False, True, True]),
    }
    # the data: near the early states only; its component 2 is far from the path's 5 and must not count
    data = TensorDict({"observation": torch.tensor([[0.0, 0.0, 9.0], [2.0, 0.0, -3.0]])}, batch_size=[2])
    policy = TensorDictModule(lambda x: x[..., :1].float(), in_keys=["observation"], out_keys=["action"])
    got = on_path(path, data, policy)
    # by hand: the path's components 0 and 1 each have mean 1 and std sqrt(4/3) (unbiased, 4 states);
    # early states sit on a data state (distance 0), each late one is 2 / std away from its nearest
    sd = math.sqrt(4 / 3)
    assert math.isclose(got["nn_early"], 0.0, abs_tol=1e-12)
    assert math.isclose(got["nn_late"], 2 / sd, rel_tol=1e-9)
    # the policy answers x[0]: early errors |0 - 1| and |2 - 1| (mean 1), late |0 - 0| and |2 - 2| (mean 0)
    assert math.isclose(got["err_early"], 1.0, rel_tol=1e-6)
    assert math.isclose(got["err_late"], 0.0, abs_tol=1e-6)


def test_on_path_matches_a_brute_force_loop():
    g = torch.Generator().manual_seed(0)
    xp = torch.randn(30, 5, generator=g, dtype=torch.float64)
    xd = torch.randn(40, 5, generator=g, dtype=torch.float64)
    late = torch.arange(30) % 3 == 0
    path = {"observation": xp, "action": torch.randn(30, 2, generator=g), "late": late}
    w = torch.randn(5, 2, generator=g)
    policy = TensorDictModule(lambda x: x.float() @ w, in_keys=["observation"], out_keys=["action"])
    got = on_path(path, TensorDict({"observation": xd}, batch_size=[40]), policy)
    mu, sd = xp.mean(0), xp.std(0)
    for half, mask in (("early", ~late), ("late", late)):
        dists, errs = [], []
        for i in torch.nonzero(mask).flatten().tolist():
            z = (xp[i] - mu) / sd
            dists.append(min(float(((z - (xd[j] - mu) / sd) ** 2).sum().sqrt()) for j in range(40)))
            errs.append(float((xp[i].float() @ w - path["action"][i]).abs().sum()))
        assert math.isclose(got[f"nn_{half}"], sum(dists) / len(dists), rel_tol=1e-9)
        assert math.isclose(got[f"err_{half}"], sum(errs) / len(errs), rel_tol=1e-5)
