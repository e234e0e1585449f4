"""The statistics of a comparison: success rates over training seeds and episodes, with intervals.

Pure NumPy / SciPy, no package imports. Used by ``lerobot-ximitator-reproduce`` for its tables.

A cell is one (task, variant, training seed): its evaluation is a 0/1 success per episode, and every
cell of a task is evaluated on the same env seeds. So two variants of the same (task, seed) are
*paired*: same demos, same training seed, same evaluation episodes. Two sources of noise matter:
the training seed (which recipe run you got) and the episodes (which start states you tried). The
intervals here account for both:

* :func:`mean_interval`: the mean over seeds of the per-seed success rates, with a Student-t 95%
  interval over seeds (it counts the episode noise only through the per-seed rates);
* :func:`paired_bootstrap`: the mean over seeds of the per-seed difference between two variants, with
  a percentile interval from a two-level bootstrap: resample the seeds, then within each resampled
  seed the episodes, keeping the pairing (the same episode indices for both variants);
* :func:`pooled_paired_bootstrap`: that difference averaged over tasks, each task resampled on its own;
* :func:`wilson_interval`: the interval of one pooled binomial rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Interval:
    """A point estimate and its interval (same units), with the number of seeds it rests on."""

    mean: float
    low: float
    high: float
    n: int

    def format(self, scale: float = 100.0, digits: int = 1) -> str:
        """E.g. ``"42.0 [35.1, 48.9] (n=5)"`` (scaled to percent by default); ``"44.0 (n=1: no
        interval)"`` where there is none (one seed)."""

        def f(x: float) -> str:
            return (
                f"{round(scale * x, digits) + 0.0:.{digits}f}"  # + 0.0: a mean of -1e-17 prints 0.0, not -0.0
            )

        if np.isnan(self.low) or np.isnan(self.high):
            return f"{f(self.mean)} (n={self.n}: no interval)"
        return f"{f(self.mean)} [{f(self.low)}, {f(self.high)}] (n={self.n})"


def mean_interval(per_seed: np.ndarray, level: float = 0.95) -> Interval:
    """Mean of per-seed values (S,) with a Student-t interval over seeds (NaN bounds for one seed: a
    single seed says nothing about the seed-to-seed spread, and a zero-width interval would read as
    certainty)."""
    from scipy import stats

    x = np.asarray(per_seed, dtype=np.float64)
    n = x.size
    if n == 0:
        raise ValueError("mean_interval needs at least one seed")
    mean = float(x.mean())
    if n == 1:
        return Interval(mean, float("nan"), float("nan"), 1)
    half = float(stats.t.ppf(0.5 + level / 2, n - 1) * x.std(ddof=1) / np.sqrt(n))
    return Interval(mean, mean - half, mean + half, n)


def wilson_interval(successes: int, trials: int, level: float = 0.95) -> Interval:
    """Wilson score interval of a pooled rate ``successes / trials``."""
    from scipy import stats

    if trials <= 0:
        raise ValueError("wilson_interval needs trials > 0")
    z = float(stats.norm.ppf(0.5 + level / 2))
    p = successes / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * np.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return Interval(p, float(centre - half), float(centre + half), trials)


@dataclass(frozen=True)
class PairedDifference:
    """``a - b`` over seeds: its mean, bootstrap interval, P(a - b > 0) and P(a - b < 0) under the bootstrap
    (they need not sum to 1: a replicate can tie), per-seed values."""

    interval: Interval
    prob_positive: float
    prob_negative: float
    per_seed: tuple[float, ...]


def paired_bootstrap(
    a: np.ndarray, b: np.ndarray, samples: int = 10_000, level: float = 0.95, seed: int = 0
) -> PairedDifference:
    """Two-level paired bootstrap of the mean per-seed success difference ``a - b``.

    Args:
        a, b: (S, E) 0/1 successes of two variants, row s = training seed s, column e = evaluation
            episode e (the same env seed in both).
        samples: bootstrap replicates.
        level: interval coverage.
        seed: the bootstrap's RNG seed (the result is a function of the data and this seed).
    Returns:
        the observed mean difference over seeds with its percentile interval, the bootstrap
        probabilities that the difference is > 0 and < 0, and the per-seed differences.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 2 or a.size == 0:
        raise ValueError(
            f"paired_bootstrap needs two (seeds, episodes) arrays of one shape, got {a.shape}, {b.shape}"
        )
    diff = a - b  # (S, E): the pairing is kept by resampling columns of this one array
    per_seed = diff.mean(axis=1)
    replicates = _replicates(diff, samples, np.random.default_rng(seed))
    return _difference(float(per_seed.mean()), replicates, level, a.shape[0], per_seed)


def pooled_paired_bootstrap(
    groups: list[tuple[np.ndarray, np.ndarray]], samples: int = 10_000, level: float = 0.95, seed: int = 0
) -> PairedDifference:
    """The paired difference ``a - b`` averaged over several tasks, each task weighing the same.

    Each task's mean per-seed difference is computed as in :func:`paired_bootstrap`, and the pooled
    difference is their mean. The bootstrap is stratified: every replicate resamples each task's seeds and
    episodes on its own (the tasks are fixed, not drawn), then averages the tasks' replicate means.

    Args:
        groups: per task, the (S_t, E_t) 0/1 successes of the two variants (seeds and episode counts may
            differ between tasks).
        samples, level, seed: as in :func:`paired_bootstrap`; one task gives exactly its interval and
            probabilities.
    Returns:
        the pooled mean difference with its interval (``n``: the fewest seeds of any task), the bootstrap
        probabilities of > 0 and < 0, and in ``per_seed`` each task's mean difference, in order.
    """
    if not groups:
        raise ValueError("pooled_paired_bootstrap needs at least one task")
    rng = np.random.default_rng(seed)
    task_means, task_replicates = [], []
    for a, b in groups:
        a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
        if a.shape != b.shape or a.ndim != 2 or a.size == 0:
            raise ValueError(
                "pooled_paired_bootstrap needs per task two (seeds, episodes) arrays of one shape, got "
                f"{a.shape}, {b.shape}"
            )
        task_means.append(float((a - b).mean(axis=1).mean()))
        task_replicates.append(_replicates(a - b, samples, rng))
    replicates = np.mean(task_replicates, axis=0)
    n = min(np.asarray(a).shape[0] for a, _ in groups)
    return _difference(float(np.mean(task_means)), replicates, level, n, np.array(task_means))


def _replicates(diff: np.ndarray, samples: int, rng: np.random.Generator) -> np.ndarray:
    """(samples,) bootstrap means of an (S, E) difference array: seeds resampled, then episodes within each."""
    n_seeds, n_episodes = diff.shape
    seeds = rng.integers(0, n_seeds, size=(samples, n_seeds))
    episodes = rng.integers(0, n_episodes, size=(samples, n_seeds, n_episodes))
    return diff[seeds[..., None], episodes].mean(axis=(1, 2))


def _difference(
    mean: float, replicates: np.ndarray, level: float, n: int, per_seed: np.ndarray
) -> PairedDifference:
    lo, hi = np.quantile(replicates, [0.5 - level / 2, 0.5 + level / 2])
    return PairedDifference(
        Interval(mean, float(lo), float(hi), n),
        float((replicates > 0).mean()),
        float((replicates < 0).mean()),
        tuple(float(x) for x in per_seed),
    )
