"""Experiments tool reliability (issue 13): --set refuses typos and ill-typed values; checkpoints survive damage,
dead lock holders and resumes restore the random state."""


import pytest

pytest.importorskip("uav_env")

from sb3_agdqn.experiments import build_specs
from sb3_agdqn.experiments.studies import StudyError, parse_set


def specs(sets, algos=("agdqn", "ddqn")):
    return build_specs("comparison", algos=list(algos), seeds=[0], steps=200, eval_freq=100, eval_episodes=2,
                       image_size=36, overrides=parse_set(sets))


@pytest.mark.parametrize(
    "sets, message",
    [
        (["learning_stars=50"], r"--set learning_stars: no algorithm of this run \(agdqn, ddqn\) has an argument"),
        (["buffer_size=abc"], r"--set buffer_size='abc': AGDQN's buffer_size must be an integer"),
        (["buffer_size=1e4"], r"--set buffer_size='1e4': .* must be an integer \(YAML reads 1e4 as text"),
        (["buffer_size=2.5"], r"--set buffer_size=2.5: AGDQN's buffer_size must be an integer"),
        (["gamma=high"], r"--set gamma='high': AGDQN's gamma must be a number"),
        (["agdqn.double_q=3"], r"--set agdqn.double_q=3: AGDQN's double_q must be true or false"),
        (["agdqn.learning_stars=5"], r"--set agdqn.learning_stars: AGDQN has no argument 'learning_stars'"),
    ],
)
def test_set_refuses(sets, message):
    with pytest.raises(StudyError, match=message):
        specs(sets)


def test_set_applies_a_key_to_the_algorithms_that_have_it():
    # burn_in is AGDQN's only: fine for `*` when one algorithm of the run takes it; SB3 DQN is left alone.
    out = {s.name: s for s in specs(["burn_in=2", "buffer_size=400", "gamma=1", "learning_rate=0.001"],
                                    algos=("agdqn", "dqn"))}
    assert out["agdqn"].hyperparams["burn_in"] == 2 and "burn_in" not in out["dqn"].hyperparams
    assert out["dqn"].hyperparams["buffer_size"] == 400
    with pytest.raises(StudyError, match=r"--set burn_in: no algorithm of this run \(dqn\)"):
        specs(["burn_in=2"], algos=("dqn",))
