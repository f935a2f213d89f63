"""sb3_agdqn.experiments.stats against rliable (Agarwal et al. 2021) on the same scores (the `[stats]` extra)."""

import numpy as np
import pytest

from sb3_agdqn.experiments.stats import iqm, probability_of_improvement, stratified_bootstrap_ci

rly = pytest.importorskip("rliable.library")
metrics = pytest.importorskip("rliable.metrics")
# arch (under rliable) warns that `random_state` will go; rliable 1.2 still passes it.
pytestmark = pytest.mark.filterwarnings("ignore:random_state is deprecated:FutureWarning")

SCORES = {
    # per seed x task, like the comparison study's final success rates (10 seeds, 3 tasks)
    "agdqn": np.random.default_rng(0).uniform(0.1, 0.6, size=(10, 3)),
    "drqn": np.random.default_rng(1).uniform(0.2, 0.7, size=(10, 3)),
}


@pytest.mark.parametrize("n", [1, 3, 4, 7, 10, 30])
def test_iqm_matches_rliable(n):
    scores = np.random.default_rng(n).normal(size=(n, 2))
    assert iqm(scores) == pytest.approx(float(metrics.aggregate_iqm(scores)), abs=1e-12)


@pytest.mark.parametrize("statistic", ["mean", "iqm"])
def test_stratified_bootstrap_ci_matches_rliable(statistic):
    """Same percentile interval up to the Monte Carlo error of two different random streams."""
    ours_stat = iqm if statistic == "iqm" else (lambda x: float(np.mean(x)))
    theirs_stat = metrics.aggregate_iqm if statistic == "iqm" else metrics.aggregate_mean
    _, intervals = rly.get_interval_estimates(
        SCORES, lambda x: np.array([theirs_stat(x)]), reps=4000, random_state=np.random.RandomState(0)
    )
    for name, scores in SCORES.items():
        low, high = stratified_bootstrap_ci(scores, statistic=ours_stat, n_resamples=4000, seed=0)
        ref_low, ref_high = (float(v) for v in intervals[name][:, 0])
        width = ref_high - ref_low
        assert low == pytest.approx(ref_low, abs=0.05 * width)
        assert high == pytest.approx(ref_high, abs=0.05 * width)


@pytest.mark.parametrize(("nx", "ny"), [(3, 3), (5, 8), (10, 10)])
def test_probability_of_improvement_matches_rliable(nx, ny):
    rng = np.random.default_rng(nx * 100 + ny)
    x = np.round(rng.uniform(size=nx), 1)  # rounded: ties count one half in both
    y = np.round(rng.uniform(size=ny), 1)
    reference = float(metrics.probability_of_improvement(x[:, None], y[:, None]))
    assert probability_of_improvement(x, y) == pytest.approx(reference, abs=1e-12)
