"""The navigation protocol's pieces that do not need pybullet: the state rule and its hold."""

import pytest
import torch
from tensordict import TensorDict

from mmdil_recipes.navigation import StateRule
from torchrl_mmdil import INTERVENED, OracleIntervention


def batch(fire):
    # "state" column 0 says whether the predicate fires for that row
    return TensorDict(
        oracle_state=torch.tensor(fire, dtype=torch.float32)[:, None],
        observation=torch.zeros(len(fire), 1),
        action=torch.zeros(len(fire), 2),
        batch_size=[len(fire)],
    )


def test_state_rule_holds_control_per_row_and_resets():
    rule = StateRule(lambda s, a: s[:, 0] > 0.5, hold_steps=2)
    gate = OracleIntervention(lambda obs: torch.ones(obs.shape[0], 2), alpha=0.0, mistake=rule)
    # row 0 fires at step 0 only: the oracle drives steps 0, 1, 2; row 1 never fires; row 2 fires at step 2
    fires = [[1, 0, 0], [0, 0, 0], [0, 0, 1], [0, 0, 0], [0, 0, 0]]
    got = [gate(batch(f))[INTERVENED].tolist() for f in fires]
    assert got == [
        [True, False, False],
        [True, False, False],
        [True, False, True],
        [False, False, True],
        [False, False, True],
    ]
    rule.reset()
    assert gate(batch([0, 0, 0]))[INTERVENED].tolist() == [False, False, False]
    plain = StateRule(lambda s, a: s[:, 0] > 0.5)
    assert plain(batch([1, 0]), None, torch.zeros(2, 2)).tolist() == [True, False]
    with pytest.raises(ValueError, match="hold_steps"):
        StateRule(lambda s, a: s, hold_steps=-1)
    with pytest.raises(ValueError, match="predicate"):
        StateRule(None)


def test_the_claims_table_applies_its_rules_to_hand_made_rows():
    from mmdil_recipes.navigation import claims_markdown

    def row(method, it, ratio, labels, collision=0):
        return {
            "variant": "static",
            "method": method,
            "iteration": it,
            "intervention_ratio_mean": ratio,
            "cumulative_labels": labels,
            "train_collision": collision,
            "train_out_of_track": 0,
            "train_cut": 0,
        }

    rows = [
        row("mmdil", 0, 0.3, 100),
        row("mmdil", 1, 0.1, 120),
        row("mmdil", 2, 0.0, 130),
        row("mmdil", 3, 0.0, 130),
        row("dagger", 0, 0.3, 100),
        row("dagger", 1, 0.2, 200),
        row("dagger", 2, 0.1, 300),
        row("dagger", 3, 0.05, 400),
    ]
    text = claims_markdown(rows)
    lines = {line.split(" | ")[0]: line for line in text.splitlines()}
    assert (
        "MMD-IL (default): yes"
        in lines["| MMD-IL's training is safe: the oracle takes over before a mistake; DAgger's runs must be stopped"]
    )
    assert "MMD-IL (default) 130; DAgger 400" in lines["| MMD-IL needs far fewer oracle labels"]
    static = next(v for k, v in lines.items() if k.startswith("| static"))
    assert "0 from iteration 2" in static and "MMD-IL (default): yes" in static
    rows[1]["train_collision"] = 1  # one collision in training: not safe
    assert "MMD-IL (default): no" in claims_markdown(rows).splitlines()[2]
