import pytest
import torch
from conftest import make_point_env, point_oracle

from torchrl_mmdil import (
    MMDIL,
    DAgger,
    DecisionTreeLearner,
    HGDAgger,
    OracleIntervention,
    beta_schedule,
    evaluate,
    oracle_demonstrations,
)


def run_mmdil(seed=0, iterations=8, alpha=0.2, variant="paper"):
    algo = MMDIL(
        make_point_env(),
        point_oracle,
        DecisionTreeLearner(max_depth=4),
        alpha=alpha,
        gamma=0.2,
        frames_per_iteration=60,
        seed=seed,
        progress=False,
        variant=variant,
    )
    return algo, algo.train(iterations)


def test_mmdil_end_to_end_interventions_fall():
    algo, records = run_mmdil()
    iv = [r.interventions for r in records[1:]]
    assert sum(iv[:2]) / 2 > 1.3 * (sum(iv[-3:]) / 3)
    # bookkeeping: one partition and one expert per non-empty iteration, labels == interventions
    nonempty = [r for r in records[1:] if r.labels]
    assert algo.buffer.sizes == [records[0].labels] + [r.labels for r in nonempty]
    assert algo.policy.num_experts == len(algo.buffer) == records[-1].num_experts
    assert all(r.labels == r.interventions <= r.queries <= r.steps == 60 for r in records[1:])
    assert records[-1].cumulative_labels == sum(algo.buffer.sizes)
    assert [r.policy.num_experts for r in records] == [r.num_experts for r in records]
    # each expert was trained on its own partition alone: it reproduces that partition's labels
    for k in range(algo.policy.num_experts):
        data = algo.buffer[k]
        ref = DecisionTreeLearner(max_depth=4).fit(data["observation"], data["action"])
        assert torch.equal(algo.policy.experts[k].module(data["observation"]), ref.module(data["observation"]))
    # the learned mixture beats its first expert on the task
    env = make_point_env()
    first = evaluate(records[0].policy, env, 6, 20, seed=100).mean()
    last = evaluate(records[-1].policy, env, 6, 20, seed=100).mean()
    assert last > first


def test_mmdil_is_deterministic_for_a_seed():
    _, a = run_mmdil(seed=3, iterations=3)
    _, b = run_mmdil(seed=3, iterations=3)
    assert [r.as_dict() for r in a] == [r.as_dict() for r in b]


def test_empty_iteration_adds_no_expert():
    algo, records = run_mmdil(iterations=2, alpha=10.0)  # never queries
    assert [r.queries for r in records[1:]] == [0, 0]
    assert algo.policy.num_experts == 1 and len(algo.buffer) == 1


def test_dagger_labels_every_state_and_trains_on_the_aggregate():
    algo = DAgger(
        make_point_env(), point_oracle, DecisionTreeLearner(max_depth=4), frames_per_iteration=60, progress=False
    )
    records = algo.train(3)
    assert [r.labels for r in records] == [60, 60, 60, 60]
    assert [r.cumulative_labels for r in records] == [60, 120, 180, 240]
    assert all(r.interventions == 0 for r in records[1:])  # beta_i = 0 for i >= 1
    data = algo.buffer.all()
    assert torch.equal(data["action"], point_oracle(data["observation"]))  # every label is pi*(s)
    ref = DecisionTreeLearner(max_depth=4).fit(data["observation"], data["action"])
    assert torch.equal(algo.policy.module(data["observation"]), ref.module(data["observation"]))


def test_dagger_beta_schedule():
    assert beta_schedule(0.5)(2) == 0.25 and beta_schedule("zero")(1) == 0.0
    algo = DAgger(
        make_point_env(),
        point_oracle,
        DecisionTreeLearner(),
        frames_per_iteration=40,
        beta_schedule=lambda i: 1.0,
        progress=False,
    )
    records = algo.train(1)
    assert records[1].interventions == 40
    with pytest.raises(ValueError, match="beta_schedule"):
        beta_schedule(2.0)


def test_loop_arguments_validated():
    with pytest.raises(ValueError, match="frames_per_iteration"):
        MMDIL(make_point_env(), point_oracle, DecisionTreeLearner(), alpha=0.1, gamma=0.1, frames_per_iteration=0)
    with pytest.raises(ValueError, match="alpha"):
        MMDIL(make_point_env(), point_oracle, DecisionTreeLearner(), alpha=-1, gamma=0.1, frames_per_iteration=5)
    with pytest.raises(ValueError, match="learner"):
        DAgger(make_point_env(), point_oracle, object(), frames_per_iteration=5)


def test_demonstrations_are_oracle_actions():
    demo = oracle_demonstrations(make_point_env(), point_oracle, 25, seed=0)
    assert demo.batch_size == (25,)
    assert torch.allclose(demo["action"], point_oracle(demo["observation"]))


def test_on_iteration_sees_every_new_record_and_can_stop_the_loop():
    seen = []
    algo = MMDIL(
        make_point_env(),
        point_oracle,
        DecisionTreeLearner(max_depth=3),
        alpha=0.1,
        gamma=0.2,
        frames_per_iteration=30,
        seed=1,
        progress=False,
    )
    records = algo.train(3, on_iteration=seen.append)
    assert [r.iteration for r in seen] == [1, 2, 3] and all(a is b for a, b in zip(seen, records[1:]))

    class Enough(Exception):
        pass

    def stop_at_two(record):
        if record.iteration == 2:
            raise Enough

    with pytest.raises(Enough):
        DAgger(make_point_env(), point_oracle, DecisionTreeLearner(), frames_per_iteration=30, progress=False).train(
            5, on_iteration=stop_at_two
        )
    with pytest.raises(ValueError, match="on_iteration"):
        algo.train(1, on_iteration="print")


def _gate_pair(loop):
    """(the loop with the gate's options, the same loop with that gate passed in as gate=)."""
    from torchrl_mmdil import BetaSchedule, DAggerMixture, KNNNovelty, NoveltyGate, RobotGatedDAgger

    kw = dict(frames_per_iteration=30, seed=2, progress=False)
    env, learner = make_point_env(), DecisionTreeLearner(max_depth=3)
    if loop == "mmdil":
        gate = OracleIntervention(point_oracle, alpha=0.3, gamma=0.1)
        return MMDIL(env, point_oracle, learner, alpha=0.3, gamma=0.1, **kw), MMDIL(
            env, point_oracle, learner, gate=gate, **kw
        )
    if loop == "mmdil_rate":
        gate = OracleIntervention(point_oracle, query_rate=0.3, gamma=0.1, hold=2)
        a = MMDIL(env, point_oracle, learner, query_rate=0.3, gamma=0.1, hold=2, **kw)
        return a, MMDIL(env, point_oracle, learner, gate=gate, **kw)
    if loop == "hgdagger":
        gate = OracleIntervention(point_oracle, alpha=0.0, gamma=0.1)
        return HGDAgger(env, point_oracle, learner, gamma=0.1, **kw), HGDAgger(
            env, point_oracle, learner, gate=gate, **kw
        )
    if loop == "dagger":
        gate = DAggerMixture(point_oracle, BetaSchedule(0.5), generator=torch.Generator().manual_seed(2))
        return DAgger(env, point_oracle, learner, beta_schedule=0.5, **kw), DAgger(
            env, point_oracle, learner, gate=gate, **kw
        )
    gate = NoveltyGate(point_oracle, KNNNovelty(seed=2), query_rate=0.3, gamma=0.1)
    a = RobotGatedDAgger(env, point_oracle, learner, gamma=0.1, novelty="knn", query_rate=0.3, **kw)
    return a, RobotGatedDAgger(env, point_oracle, learner, gate=gate, **kw)


@pytest.mark.parametrize("loop", ["mmdil", "mmdil_rate", "hgdagger", "dagger", "gated_knn"])
def test_a_gate_passed_in_runs_as_the_one_the_loop_builds(loop):
    demo = oracle_demonstrations(make_point_env(), point_oracle, 30, seed=0)
    built, given = _gate_pair(loop)
    assert given.fingerprint() == built.fingerprint()  # a checkpoint of one resumes with the other
    want, got = built.train(3, demonstrations=demo), given.train(3, demonstrations=demo)
    assert [r.as_dict() for r in got] == [r.as_dict() for r in want]
    assert torch.equal(given.buffer.all()["action"], built.buffer.all()["action"])


class Counter:
    """An oracle object (point_oracle), for two instances of one class."""

    def __call__(self, obs):
        return point_oracle(obs)


def test_a_gate_passed_in_that_does_not_fit_is_refused():
    from torchrl_mmdil import DAggerMixture, KNNNovelty, NoveltyGate, RobotGatedDAgger
    from torchrl_mmdil.keys import NOVELTY

    kw = dict(frames_per_iteration=30, progress=False)
    env, learner = make_point_env(), DecisionTreeLearner(max_depth=3)
    gate = OracleIntervention(point_oracle, alpha=0.3, gamma=0.1)
    for make, match in [
        (lambda: MMDIL(env, point_oracle, learner, alpha=0.3, gamma=0.1, gate=gate, **kw), r"\['alpha', 'gamma'\]"),
        (lambda: MMDIL(env, point_oracle, learner, gate=DAggerMixture(point_oracle), **kw), "OracleIntervention"),
        (lambda: MMDIL(env, lambda obs: -obs, learner, gate=gate, **kw), "the loop's oracle is <lambda>"),
        (  # two oracles of one name: said so (not "asks Counter, the loop's oracle is Counter")
            lambda: MMDIL(env, Counter(), learner, gate=OracleIntervention(Counter(), alpha=0.3, gamma=0.1), **kw),
            r"gate asks a Counter that is not the loop's oracle \(two oracles of one name\)",
        ),
        (
            lambda: MMDIL(
                env, point_oracle, learner, gate=OracleIntervention(point_oracle, 0.3, 0.1, observation_key="x"), **kw
            ),
            "observation_key",
        ),
        (
            lambda: MMDIL(
                env, point_oracle, learner, gate=OracleIntervention(point_oracle, 0.3, 0.1, score_key=NOVELTY), **kw
            ),
            "score_key",
        ),
        (lambda: HGDAgger(env, point_oracle, learner, gate=gate, **kw), "watches every step"),
        (
            lambda: HGDAgger(env, point_oracle, learner, gate=NoveltyGate(point_oracle, KNNNovelty(), alpha=0.0), **kw),
            "watches every step",
        ),
        (
            lambda: HGDAgger(
                env, point_oracle, learner, gate=OracleIntervention(point_oracle, 0.0, 0.1, labels="queried"), **kw
            ),
            "labels='intervened'",
        ),
        (lambda: DAgger(env, point_oracle, learner, gate=DAggerMixture(point_oracle), **kw), "torch.Generator"),
        (
            lambda: RobotGatedDAgger(
                env, point_oracle, learner, novelty="knn", gate=NoveltyGate(point_oracle, KNNNovelty(), alpha=0.5), **kw
            ),
            r"\['novelty'\]",
        ),
    ]:
        with pytest.raises(ValueError, match=match):
            make()


def _same_run(a, b, demo):
    """Both loops trained 3 iterations on ``demo``: the same records, data and final policy's actions."""
    want, got = a.train(3, demonstrations=demo), b.train(3, demonstrations=demo)
    assert [(r.as_dict(), r.alpha, r.num_partitions) for r in got] == [
        (r.as_dict(), r.alpha, r.num_partitions) for r in want
    ]
    assert torch.equal(b.buffer.all()["action"], a.buffer.all()["action"])
    states = a.buffer.all().select("observation")
    assert torch.equal(b.policy(states.clone())["action"], a.policy(states.clone())["action"])


def test_a_loop_composed_by_hand_runs_as_the_method_it_spells_out():
    """``InteractiveLoop(env, oracle, gate, update)``: MMD-IL's default is the alpha/gamma gate with the default
    ``Mixture``, the paper's variant a ``Mixture`` with its three options, HG-DAgger the alpha=0 gate with one
    learner (``Aggregate``), BC no gate at all."""
    from torchrl_mmdil import BC, Aggregate, InteractiveLoop, Mixture

    demo = oracle_demonstrations(make_point_env(), point_oracle, 30, seed=0)
    kw = dict(frames_per_iteration=30, seed=3, progress=False)
    tree = DecisionTreeLearner(max_depth=3)

    def by_hand(gate, update):
        return InteractiveLoop(make_point_env(), point_oracle, gate, update, **kw)

    def gate(alpha):
        return OracleIntervention(point_oracle, alpha=alpha, gamma=0.1)

    _same_run(
        MMDIL(make_point_env(), point_oracle, tree, alpha=0.3, gamma=0.1, **kw), by_hand(gate(0.3), Mixture(tree)), demo
    )
    paper = Mixture(tree, routing="min", min_expert_size=1, expert_data="own")
    _same_run(
        MMDIL(make_point_env(), point_oracle, tree, alpha=0.3, gamma=0.1, variant="paper", **kw),
        by_hand(gate(0.3), paper),
        demo,
    )
    _same_run(
        HGDAgger(make_point_env(), point_oracle, tree, gamma=0.1, **kw), by_hand(gate(0.0), Aggregate(tree)), demo
    )
    _same_run(BC(make_point_env(), point_oracle, tree, **kw), by_hand(None, Aggregate(tree)), demo)


def test_a_loop_trains_once():
    """A second ``train()`` of a trained loop is refused before the oracle drives a new D_0 (its labels would join
    the last run's data); the same loop resumes from its ``checkpoint_dir``."""
    calls = []

    def oracle(obs):
        calls.append(obs.shape[0])
        return point_oracle(obs)

    for algo in (
        MMDIL(make_point_env(), oracle, DecisionTreeLearner(3), alpha=0.3, gamma=0.1, frames_per_iteration=20),
        HGDAgger(make_point_env(), oracle, DecisionTreeLearner(3), gamma=0.1, frames_per_iteration=20),
    ):
        algo.progress = False
        algo.train(1)
        asked = len(calls)
        with pytest.raises(ValueError, match="a loop \\(and its update\\) trains once"):
            algo.train(2)
        assert len(calls) == asked


def test_a_loops_parts_that_do_not_fit_are_refused_naming_them():
    from torchrl_mmdil import Aggregate, InteractiveLoop, Mixture

    env, tree = make_point_env(), DecisionTreeLearner(max_depth=3)
    for gate, update, match in [
        (None, tree, r"update must be an Update \(Mixture, Aggregate\), got DecisionTreeLearner; wrap the learner"),
        (None, Aggregate(tree, observation_key="x"), "update reads observation_key='x'"),
        (point_oracle, Aggregate(tree), "gate must be an OracleGate"),
        (OracleIntervention(lambda obs: -obs, alpha=0.0), Aggregate(tree), "the loop's oracle"),
    ]:
        with pytest.raises(ValueError, match=match):
            InteractiveLoop(env, point_oracle, gate, update, frames_per_iteration=10)
    from torchrl_mmdil import DAggerMixture, MMDIndex, MMDNovelty, NoveltyGate

    novelty = MMDNovelty(MMDIndex())
    for gate, update, match in [  # parts that exist alone but not together: refused before the oracle is asked
        (OracleIntervention(point_oracle, alpha=0.3), Aggregate(tree), r"reads \[\('mmdil', 'mmd'\)\]"),
        (NoveltyGate(point_oracle, novelty, alpha=0.3), Aggregate(tree), "build the update with it"),
        (DAggerMixture(point_oracle), Aggregate(tree), "torch.Generator"),
    ]:
        with pytest.raises(ValueError, match=match):
            InteractiveLoop(env, point_oracle, gate, update, frames_per_iteration=10)
    InteractiveLoop(
        env, point_oracle, NoveltyGate(point_oracle, novelty, alpha=0.3), Aggregate(tree, index=novelty.index), 10
    )
    InteractiveLoop(env, point_oracle, OracleIntervention(point_oracle, alpha=0.3), Mixture(tree), 10)
    for options, match in [
        (dict(routing="max"), "routing must be one of"),
        (dict(min_expert_size=0), "min_expert_size must be an int >= 1"),
        (dict(expert_data="all"), "expert_data must be one of"),
        (dict(temperature=0.0), "temperature must be a positive number"),
    ]:
        with pytest.raises(ValueError, match=match):
            Mixture(tree, **options)


def test_every_method_passes_the_loop_what_it_was_given():
    """``loop_arguments(locals())``: a method's loop holds the values it was called with, not a local made since."""
    from torchrl_mmdil import BC, RobotGatedDAgger

    env, tree = make_point_env(), DecisionTreeLearner(max_depth=3)
    kw = dict(frames_per_iteration=17, seed=7, progress=False, safety_keys=())
    for loop in (
        MMDIL(env, point_oracle, tree, alpha=0.3, gamma=0.1, **kw),
        HGDAgger(env, point_oracle, tree, gamma=0.1, **kw),
        DAgger(env, point_oracle, tree, **kw),
        RobotGatedDAgger(env, point_oracle, tree, gamma=0.1, alpha=0.3, novelty="knn", **kw),
        BC(env, point_oracle, tree, **kw),
    ):
        got = (loop.env, loop.oracle, loop.frames_per_iteration, loop.seed, loop.progress, loop.workers)
        assert got == (env, point_oracle, 17, 7, False, 1), type(loop).__name__


def test_every_method_takes_the_loops_arguments_with_its_defaults():
    """A method passes ``LOOP_ARGUMENTS`` on from its ``locals()``: each lists all of them, with the loop's
    defaults (a method whose ``seed`` defaulted otherwise would differ from the loop composed by hand)."""
    import inspect

    from torchrl_mmdil import BC, InteractiveLoop, RobotGatedDAgger
    from torchrl_mmdil.algorithms.inputs import LOOP_ARGUMENTS

    loop = inspect.signature(InteractiveLoop.__init__).parameters
    assert set(LOOP_ARGUMENTS) == set(loop) - {"self", "gate", "update"}
    for method in (MMDIL, HGDAgger, DAgger, RobotGatedDAgger, BC):
        params = inspect.signature(method.__init__).parameters
        for name in LOOP_ARGUMENTS:
            assert name in params, (method.__name__, name)
            if loop[name].default is not inspect.Parameter.empty:  # (frames_per_iteration: required, or None)
                assert params[name].default == loop[name].default, (method.__name__, name)
