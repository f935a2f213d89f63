"""
Aggregate statistics over seeds, in numpy: the interquartile mean and (stratified) percentile bootstrap
confidence intervals, as in ``rliable`` (Agarwal et al. 2021).

``rliable`` 1.2 installs without a new torch but does not import next to pandas 3 (its ``arch`` dependency
fails at import), so these ~40 lines replace it; the definitions follow rliable's: IQM is
``scipy.stats.trim_mean(x, 0.25)`` over all runs, the bootstrap resamples runs with replacement within each
task (stratified) and takes percentiles of the statistic.
"""

from collections.abc import Callable

import numpy as np


def iqm(values: np.ndarray | list[float]) -> float:
    """
    Interquartile mean: the mean of the values left after cutting ``floor(n / 4)`` from each end of the
    sorted values (scipy's ``trim_mean(x, 0.25)``; with fewer than 4 values it is the plain mean).

    :param values: scores of any shape (flattened), NaN not allowed
    :return: the IQM (NaN for no values)
    """
    x = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if x.size == 0:
        return float("nan")
    cut = int(0.25 * x.size)
    return float(x[cut : x.size - cut].mean())


def _mean(scores: np.ndarray) -> float:
    return float(np.mean(scores))


def stratified_bootstrap_ci(
    scores: np.ndarray | list[float],
    statistic: Callable[[np.ndarray], float] = _mean,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """
    Percentile bootstrap confidence interval of ``statistic`` over runs.

    :param scores: ``(n_runs,)`` or ``(n_runs, n_tasks)``; runs are resampled with replacement within each
        task (column), independently per task (rliable's stratified bootstrap)
    :param statistic: maps a resampled ``(n_runs, n_tasks)`` array to a number (default: the mean; pass
        :func:`iqm` for the IQM's interval)
    :param n_resamples: bootstrap resamples
    :param confidence: coverage of the interval, in (0, 1)
    :param seed: seed of the resampling (the interval is deterministic given it)
    :return: ``(low, high)``; ``(nan, nan)`` for no runs
    """
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"`confidence` must be in (0, 1), got {confidence}")
    if n_resamples < 1:
        raise ValueError(f"`n_resamples` must be >= 1, got {n_resamples}")
    data = np.asarray(scores, dtype=np.float64)
    if data.ndim == 1:
        data = data[:, None]
    if data.ndim != 2:
        raise ValueError(f"`scores` must be (n_runs,) or (n_runs, n_tasks), got shape {data.shape}")
    n_runs, n_tasks = data.shape
    if n_runs == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    index = rng.integers(0, n_runs, size=(n_resamples, n_runs, n_tasks))
    resampled = np.take_along_axis(np.broadcast_to(data, (n_resamples, n_runs, n_tasks)), index, axis=1)
    stats = np.array([statistic(sample) for sample in resampled])
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(stats, [tail, 100.0 - tail])
    return float(low), float(high)


def bootstrap_band(
    curves: np.ndarray, n_resamples: int = 1000, confidence: float = 0.95, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Mean learning curve over seeds and its pointwise bootstrap confidence band.

    :param curves: ``(n_seeds, n_points)``; NaN marks a point a seed has not reached (left out there)
    :param n_resamples: bootstrap resamples per point
    :param confidence: coverage of the band
    :param seed: seed of the resampling
    :return: ``mean``, ``low``, ``high``, each ``(n_points,)``
    """
    curves = np.asarray(curves, dtype=np.float64)
    mean, low, high = (np.full(curves.shape[1], np.nan) for _ in range(3))
    for point in range(curves.shape[1]):
        column = curves[:, point]
        column = column[~np.isnan(column)]
        if column.size == 0:
            continue
        mean[point] = column.mean()
        low[point], high[point] = stratified_bootstrap_ci(column, n_resamples=n_resamples,
                                                          confidence=confidence, seed=seed + point)
    return mean, low, high
