"""The comparison statistics of the reproduce runner: intervals over seeds, the paired bootstrap, the tables."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats as scipy_stats

from lerobot_ximitator.cli.reproduce import ReproduceConfig, VariantSpec
from lerobot_ximitator.cli.reproduce_report import answer, comparison_tables, markdown_table
from lerobot_ximitator.stats import (
    Interval,
    PairedDifference,
    mean_interval,
    paired_bootstrap,
    pooled_paired_bootstrap,
    wilson_interval,
)


def test_mean_interval_is_the_student_t_interval_over_seeds():
    x = np.array([0.2, 0.4, 0.3, 0.5, 0.1])
    got = mean_interval(x)
    half = scipy_stats.t.ppf(0.975, 4) * x.std(ddof=1) / np.sqrt(5)
    assert got.mean == pytest.approx(0.3) and got.n == 5
    assert (got.low, got.high) == pytest.approx((0.3 - half, 0.3 + half))
    one = mean_interval(np.array([0.4]))  # one seed: no interval, said so (not a zero-width one)
    assert one.mean == 0.4 and np.isnan(one.low) and np.isnan(one.high)
    assert one.format() == "40.0 (n=1: no interval)" and got.format().endswith("(n=5)")


def test_wilson_interval_of_a_known_case():
    got = wilson_interval(8, 10)  # textbook value: 0.490 .. 0.943
    assert got.low == pytest.approx(0.4902, abs=1e-3) and got.high == pytest.approx(0.9433, abs=1e-3)


def test_paired_bootstrap_extremes():
    a = np.ones((3, 20))
    same = paired_bootstrap(a, a)
    assert (same.interval.mean, same.interval.low, same.interval.high, same.prob_positive) == (0, 0, 0, 0)
    assert same.prob_negative == 0  # every replicate ties: neither side
    better = paired_bootstrap(a, np.zeros((3, 20)))
    assert (better.interval.low, better.interval.high, better.prob_positive, better.prob_negative) == (
        1,
        1,
        1,
        0,
    )
    assert better.per_seed == (1.0, 1.0, 1.0)


def test_paired_bootstrap_keeps_the_pairing_of_episodes():
    """b is a with 5 of 100 successes per seed turned into failures: a true +5 points that pairing sees
    sharply. Resampling a's and b's episodes independently would give an interval about 3x wider
    (about +-6 points) and include 0."""
    rng = np.random.default_rng(0)
    a = (rng.random((5, 100)) < 0.5).astype(int)
    b = a.copy()
    for s in range(5):
        b[s, np.flatnonzero(a[s])[:5]] = 0
    d = paired_bootstrap(a, b, seed=1)
    assert d.interval.mean == pytest.approx(0.05)
    assert 0 < d.interval.low < 0.05 < d.interval.high < 0.08
    assert d.prob_positive == 1.0


def test_paired_bootstrap_sees_the_seed_to_seed_spread():
    """Per-seed differences of +30 and -30 points average to 0 with an interval wider than the episodes
    alone would give (an episode-only bootstrap of 400 paired episodes: about +-5 points)."""
    a = np.zeros((4, 100))
    b = np.zeros((4, 100))
    a[0, :30] = a[1, :30] = 1
    b[2, :30] = b[3, :30] = 1
    d = paired_bootstrap(a, b)
    assert d.interval.mean == pytest.approx(0.0)
    assert d.interval.low < -0.1 and d.interval.high > 0.1


def test_paired_bootstrap_rejects_unpaired_shapes():
    with pytest.raises(ValueError, match="one shape"):
        paired_bootstrap(np.ones((2, 10)), np.ones((2, 9)))


def test_pooled_bootstrap_of_one_task_is_the_paired_bootstrap():
    rng = np.random.default_rng(3)
    a, b = rng.integers(0, 2, (4, 30)), rng.integers(0, 2, (4, 30))
    pooled, one = pooled_paired_bootstrap([(a, b)]), paired_bootstrap(a, b)
    # the same draws: the same interval and probabilities; per_seed holds the one task's mean
    assert (pooled.interval, pooled.prob_positive, pooled.prob_negative) == (
        one.interval,
        one.prob_positive,
        one.prob_negative,
    )
    assert pooled.per_seed == pytest.approx((one.interval.mean,))


def test_pooled_bootstrap_weighs_tasks_alike_and_resamples_them_apart():
    # task A: 2 seeds, a wins every episode (+1); task B: 5 seeds, a tie everywhere (0). Each task weighs
    # the same, so the pooled difference is 0.5, not the seed-weighted 2/7; and since the tasks are fixed
    # strata, every replicate is exactly 0.5 (a bootstrap over the pooled seeds would spread from 0 to 1)
    a_task = (np.ones((2, 10)), np.zeros((2, 10)))
    b_task = (np.ones((5, 8)), np.ones((5, 8)))
    d = pooled_paired_bootstrap([a_task, b_task])
    assert (d.interval.mean, d.interval.low, d.interval.high) == (0.5, 0.5, 0.5)
    assert d.per_seed == (1.0, 0.0) and d.interval.n == 2 and d.prob_positive == 1.0
    with pytest.raises(ValueError, match="per task two"):
        pooled_paired_bootstrap([a_task, (np.ones((2, 10)), np.ones((3, 10)))])
    with pytest.raises(ValueError, match="at least one task"):
        pooled_paired_bootstrap([])


def test_comparison_tables_pool_the_tasks_once_every_task_has_a_pair():
    def cells(task, variant, successes, seeds=(0, 1)):
        return [{"task": task, "variant": variant, "seed": s, "successes": successes} for s in seeds]

    cfg = _cfg(tasks=["reach-v3", "push-v3"], compare=[["x_dp3", "dp3"]])
    rows = cells("reach-v3", "x_dp3", [1, 1, 1, 1]) + cells("reach-v3", "dp3", [0, 0, 0, 0])
    rows += cells("push-v3", "x_dp3", [1, 0, 1, 0])
    assert "over all tasks" not in comparison_tables(rows, cfg)  # push-v3 has no dp3 cell yet
    rows += cells("push-v3", "dp3", [1, 0, 1, 0])
    text = comparison_tables(rows, cfg)
    assert (
        "### over all tasks" in text
        and "| x_dp3 - dp3 | 50.0 [50.0, 50.0] (n=2), P(>0) = 1.00 | +100.0, +0.0 |" in text
    )
    assert "**x_dp3 beats dp3** by 50.0 points" in text.split("### over all tasks")[1]
    assert "over all tasks" not in comparison_tables(rows, _cfg(compare=[["x_dp3", "dp3"]]))  # one task


def _cfg(**kw) -> ReproduceConfig:
    variants = [VariantSpec("x_dp3", "x_dp3"), VariantSpec("dp3", "dp3")]
    kw.setdefault("tasks", ["reach-v3"])
    return ReproduceConfig(name="t", variants=variants, seeds=[0, 1], **kw)


def test_comparison_tables_report_pairs_and_the_oracle():
    rows = [
        {
            "task": "reach-v3",
            "variant": "x_dp3",
            "seed": s,
            "successes": [1, 1, 0, 1],
            "oracle_successes": [1, 1, 1, 1],
        }
        for s in (0, 1)
    ] + [{"task": "reach-v3", "variant": "dp3", "seed": s, "successes": [1, 0, 0, 1]} for s in (0, 1)]
    text = comparison_tables(rows, _cfg(compare=[["x_dp3", "dp3"]], oracle_variants=["x_dp3"]))
    assert "| x_dp3 | 75.0 [75.0, 75.0] (n=2) | 75, 75 |" in text
    # 4 episodes: the episode bootstrap gives the difference an interval; the mean and seeds are exact
    assert "| x_dp3 - dp3 | 25.0 [" in text and text.count("| +25, +25 |") == 2
    assert "| x_dp3 with true past poses - x_dp3 | 25.0 [" in text
    assert "- **x_dp3 " in text and "- **The true past poses " in text  # each difference's sentence
    assert comparison_tables(rows, _cfg()) == ""


def _diff(
    mean: float, low: float, high: float, p: float, n: int = 5, p_neg: float | None = None
) -> PairedDifference:
    p_neg = 1 - p if p_neg is None else p_neg
    return PairedDifference(Interval(mean, low, high, n), p, p_neg, (mean,) * n)


def test_the_answer_sentence_follows_the_interval_not_the_mean():
    assert answer("x_dp3", "dp3", _diff(0.10, 0.02, 0.20, 0.99), 5).startswith(
        "**x_dp3 beats dp3** by 10.0 points"
    )
    assert answer("x_dp3", "dp3", _diff(-0.08, -0.15, -0.01, 0.01), 5).startswith(
        "**x_dp3 is behind dp3** by 8.0"
    )
    # a mean of +9 points whose interval holds 0 is no win, and a lean is said as the bootstrap's, not a result
    tie = answer("x_dp3", "dp3", _diff(0.09, -0.01, 0.20, 0.95), 5)
    assert (
        tie.startswith("**x_dp3 and dp3 are not told apart**")
        and "puts x_dp3 ahead with probability 0.95" in tie
    )
    behind = answer("x_dp3", "dp3", _diff(-0.09, -0.20, 0.01, 0.04), 5)
    assert "puts dp3 ahead with probability 0.96" in behind
    assert "neither is ahead" in answer("x_dp3", "dp3", _diff(0.01, -0.1, 0.1, 0.55), 5)
    assert "= +0.0 points" in answer("x_dp3", "dp3", _diff(-1e-17, -0.05, 0.05, 0.5), 5)  # not "-0.0"
    assert Interval(-1e-17, -0.05, 0.05, 3).format() == "0.0 [-5.0, 5.0] (n=3)"
    # one discordant episode: no replicate above 0, but most tie rather than fall below: no lean
    assert "neither is ahead with bootstrap probability 0.9 or more (P(<0) = 0.64)" in answer(
        "x_dp3", "dp3", _diff(-0.02, -0.06, 0.0, 0.0, p_neg=0.64), 5
    )
    assert "seeds done" not in tie  # all planned seeds in: the protocol's answer
    partial = answer("x_dp3", "dp3", _diff(0.10, 0.02, 0.20, 0.99, n=2), 5)
    assert partial.endswith("2 of 5 seeds done: not the protocol's answer yet.")
    one = answer("x_dp3", "dp3", _diff(0.10, 0.02, 0.20, 0.99, n=1), 5)
    assert "counts the episodes only" in one


def test_the_oracle_answer_says_whether_the_action_head_uses_the_pose_channel():
    assert answer("x_dp3", "x_dp3", _diff(0.14, 0.015, 0.255, 0.98), 5, oracle=True).startswith(
        "**The true past poses raise x_dp3's success**"
    )
    flat = answer("x_dp3", "x_dp3", _diff(0.03, -0.06, 0.14, 0.70), 5, oracle=True)
    assert flat.startswith("**The true past poses do not change x_dp3's success measurably**")


@pytest.mark.parametrize(("episodes", "points"), [(50, 7), (100, 5), (400, 2)])
def test_the_tables_binomial_note_is_for_the_protocols_episode_count(episodes, points):
    text = markdown_table([], _cfg(eval_episodes=episodes))
    assert f"sqrt(p(1-p)/{episodes}) ({points} points at p = 0.5)" in text


def test_protocol_refuses_unknown_or_non_x_names_in_compare_and_oracle():
    with pytest.raises(ValueError, match="does not have"):
        _cfg(compare=[["x_dp3", "sep_aux"]])
    with pytest.raises(ValueError, match="not X- policies"):
        _cfg(oracle_variants=["dp3"])
    with pytest.raises(ValueError, match="pairs of two different"):
        _cfg(compare=[["x_dp3", "x_dp3"]])
