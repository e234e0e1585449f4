"""The tables of ``lerobot-ximitator-reproduce``: ``results.csv``, ``results.md`` and ``results.png``.

``results.md`` has the mean +- std over seeds per task and variant (beside the paper's numbers), and, for
a protocol with ``compare`` pairs or ``oracle_variants``, each variant's mean with a 95% interval over
seeds and the paired differences with a bootstrap interval over seeds and episodes
(:mod:`lerobot_ximitator.stats`), each difference also said in a plain sentence (:func:`answer`).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from lerobot_ximitator.stats import PairedDifference, mean_interval, paired_bootstrap, pooled_paired_bootstrap

if TYPE_CHECKING:
    from lerobot_ximitator.cli.reproduce import ReproduceConfig

COLUMNS = (
    "task",
    "variant",
    "policy_type",
    "seed",
    "success",
    "oracle_success",
    "episodes",
    "wall_s",
    "commit",
)
"""The columns of results.csv (per-episode successes stay in each cell's result.json)."""


def write_tables(rows: list[dict], cfg: ReproduceConfig, out: Path) -> None:
    """``results.csv``, ``results.md`` and (with any row) ``results.png`` of ``rows`` into ``out``."""
    write_csv(rows, out / "results.csv")
    (out / "results.md").write_text(markdown_table(rows, cfg) + comparison_tables(rows, cfg))
    if rows:
        bar_chart(rows, cfg, out / "results.png")


def write_csv(rows: list[dict], path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(path)


def _stats(rows: list[dict], task: str | None, variant: str, n_tasks: int) -> tuple[float, float, int] | None:
    """Mean and std (over seeds) of the success in %, and the number of seeds; None if no cell is done.

    Over the protocol's ``n_tasks`` tasks (task None): each seed's mean over the tasks first, then mean and std over seeds; only
    seeds with every task done count (a seed with one task's cell alone would make the average that
    task's number).
    """
    picked = [r for r in rows if r["variant"] == variant and (task is None or r["task"] == task)]
    by_seed: dict[int, list[float]] = {}
    for r in picked:
        by_seed.setdefault(r["seed"], []).append(100 * r["success"])
    per_seed = [float(np.mean(v)) for v in by_seed.values() if task is not None or len(v) == n_tasks]
    if not per_seed:
        return None
    return float(np.mean(per_seed)), float(np.std(per_seed)), len(per_seed)


def markdown_table(rows: list[dict], cfg: ReproduceConfig) -> str:
    """Success (%) as mean +- std over seeds, per task and variant, an average column (over the seeds with
    every task done), the paper's number."""
    head = ["variant", *cfg.tasks, "average", "paper"]
    lines = [
        f"# {cfg.name}: success rate (%), mean +- std over seeds",
        "",
        f"{len(rows)} of {len(cfg.tasks) * len(cfg.variants) * len(cfg.seeds)} cells done; {cfg.demos} demos per task, "
        f"{cfg.steps} training steps at batch {cfg.batch_size}, {cfg.eval_episodes} evaluation episodes per cell "
        f"(env seeds from {cfg.eval_seed}), seeds {cfg.seeds}. The std is over training seeds (n in brackets); with "
        f"{cfg.eval_episodes} episodes a success rate p alone has a binomial std of about "
        f"sqrt(p(1-p)/{cfg.eval_episodes}) ({100 * math.sqrt(0.25 / cfg.eval_episodes):.0f} points at p = 0.5). "
        "The average is over the seeds with every task done.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for v in cfg.variants:
        cells = []
        for task in [*cfg.tasks, None]:
            s = _stats(rows, task, v.name, len(cfg.tasks))
            cells.append("-" if s is None else f"{s[0]:.1f} +- {s[1]:.1f} (n={s[2]})")
        paper = "-" if v.paper is None else f"{v.paper:.1f}"
        lines.append("| " + " | ".join([v.name, *cells, paper]) + " |")
    if any(v.paper is not None for v in cfg.variants):
        lines += ["", "paper: the paper's Table 1 average for the variant over its MetaWorld tasks (other tasks, "
                  "budgets and seeds than most protocols here: a reference, not a like-for-like comparison)."]  # fmt: skip
    return "\n".join(lines) + "\n"


def _episode_matrix(
    rows: list[dict], task: str, variant: str, key: str = "successes"
) -> dict[int, list[int]]:
    """``{seed: per-episode successes}`` of one (task, variant), for the cells that stored them."""
    return {r["seed"]: r[key] for r in rows if r["task"] == task and r["variant"] == variant and r.get(key)}


def comparison_tables(rows: list[dict], cfg: ReproduceConfig) -> str:
    """Per task: each variant's mean with a 95% t-interval over seeds; each ``compare`` pair's paired
    difference (two-level bootstrap over seeds and episodes); each oracle variant's gain from true past
    poses. Empty when the protocol asks for none of them."""
    if not cfg.compare and not cfg.oracle_variants:
        return ""
    lines = ["", "## Intervals and paired differences", "",
             "Success in %, mean over training seeds [95% interval]. Variants: Student-t over the per-seed rates. "
             "Differences a - b: per seed on the same demos, training seed and evaluation episodes, averaged over "
             "seeds; interval and P(a - b > 0) from a bootstrap that resamples seeds, then episodes within each "
             "seed (10,000 replicates). Only seeds done for both sides count. Below each table, each difference "
             "in a sentence: \"beats\" or \"is behind\" only where its 95% interval excludes 0.", ""]  # fmt: skip
    for task in cfg.tasks:
        lines += [f"### {task}", "", "| | mean [95% interval] (seeds) | per seed |", "|---|---|---|"]
        for v in cfg.variants:
            m = _episode_matrix(rows, task, v.name)
            if m:
                per_seed = np.array([np.mean(m[s]) for s in sorted(m)])
                per = ", ".join(f"{100 * x:.0f}" for x in per_seed)
                lines.append(f"| {v.name} | {mean_interval(per_seed).format()} | {per} |")
        answers = []
        for a, b, key_a, key_b in _pairs(cfg):
            paired = _paired_matrices(rows, task, a, b, key_a, key_b)
            if paired is None:
                continue
            d = paired_bootstrap(*paired)
            lines.append(_difference_row(a, b, key_a, d, digits=0))
            answers.append(answer(a, b, d, len(cfg.seeds), oracle=key_a == "oracle_successes"))
        lines += ["", *(f"- {s}" for s in answers), ""] if answers else [""]
    if len(cfg.tasks) > 1:
        lines += _pooled_comparisons(rows, cfg)
    return "\n".join(lines)


def _pairs(cfg: ReproduceConfig) -> list[tuple[str, str, str, str]]:
    """``(a, b, key_a, key_b)`` of each difference to report: the ``compare`` pairs on their own
    successes, then each oracle variant on the true past poses against itself on its own."""
    pairs = [(a, b, "successes", "successes") for a, b in cfg.compare]
    return pairs + [(v, v, "oracle_successes", "successes") for v in cfg.oracle_variants]


def _paired_matrices(
    rows: list[dict], task: str, a: str, b: str, key_a: str, key_b: str
) -> tuple[np.ndarray, np.ndarray] | None:
    """The (S, E) successes of ``a`` and ``b`` on the seeds done for both in ``task``; None when there is
    no such seed, or the cells' episode counts differ."""
    ma, mb = _episode_matrix(rows, task, a, key_a), _episode_matrix(rows, task, b, key_b)
    seeds = sorted(set(ma) & set(mb))
    if not seeds or len({len(ma[s]) for s in seeds} | {len(mb[s]) for s in seeds}) != 1:
        return None
    return np.array([ma[s] for s in seeds]), np.array([mb[s] for s in seeds])


def _difference_row(a: str, b: str, key_a: str, d: PairedDifference, digits: int) -> str:
    label = f"{a} with true past poses - {a}" if key_a == "oracle_successes" else f"{a} - {b}"
    per = ", ".join(f"{100 * x:+.{digits}f}" for x in d.per_seed)
    return f"| {label} | {d.interval.format()}, P(>0) = {d.prob_positive:.2f} | {per} |"


def _pooled_comparisons(rows: list[dict], cfg: ReproduceConfig) -> list[str]:
    """The ``compare`` pairs and oracle gains averaged over the protocol's tasks (each task weighs the
    same; a stratified bootstrap, :func:`pooled_paired_bootstrap`). A pair is left out until every task
    has a seed done for both sides."""
    table, answers = [], []
    for a, b, key_a, key_b in _pairs(cfg):
        groups = [_paired_matrices(rows, task, a, b, key_a, key_b) for task in cfg.tasks]
        if any(g is None for g in groups):
            continue
        d = pooled_paired_bootstrap(groups)
        table.append(_difference_row(a, b, key_a, d, digits=1))  # per task, not per seed
        answers.append(answer(a, b, d, len(cfg.seeds), oracle=key_a == "oracle_successes"))
    if not table:
        return []
    return ["### over all tasks", "",
            f"Each difference averaged over the {len(cfg.tasks)} tasks, each task weighing the same; the bootstrap "
            "resamples each task's seeds and episodes on its own. n: the fewest seeds of any task.", "",
            "| | mean [95% interval] | per task |", "|---|---|---|", *table, "",
            *(f"- {s}" for s in answers), ""]  # fmt: skip


def answer(a: str, b: str, d: PairedDifference, seeds_planned: int, oracle: bool = False) -> str:
    """The plain sentence for one paired difference ``a - b``: which side is ahead, by how much, with what
    confidence, and on how many of the planned seeds. "Ahead" and "behind" need the 95% interval to
    exclude 0; otherwise the two are "not told apart", whatever the mean says. ``oracle``: ``b`` is ``a``
    on its own past poses and ``a`` the same checkpoint on the true ones."""
    # rounded, + 0.0: a difference of -1e-17 reads "+0.0", not "-0.0"
    m, lo, hi = (round(100 * x, 1) + 0.0 for x in (d.interval.mean, d.interval.low, d.interval.high))
    n = d.interval.n
    stat = f"{m:+.1f} points [{lo:+.1f}, {hi:+.1f}], P(>0) = {d.prob_positive:.2f}"
    if oracle:
        if lo > 0:
            text = (f"**The true past poses raise {a}'s success** ({stat}): its action head uses the pose "
                    "channel, and its own pose estimates cost it.")  # fmt: skip
        elif hi < 0:
            text = f"**The true past poses lower {a}'s success** ({stat})."
        else:
            text = (f"**The true past poses do not change {a}'s success measurably** ({stat}): no evidence "
                    "here that its action head relies on the pose channel.")  # fmt: skip
    elif lo > 0:
        text = f"**{a} beats {b}** by {m:.1f} points ({a} - {b} = {stat})."
    elif hi < 0:
        text = f"**{a} is behind {b}** by {-m:.1f} points ({a} - {b} = {stat})."
    else:
        # a one-sided lean the two-sided 95% interval does not confirm: said, but not as a result. P(a < b)
        # is counted on its own, not as 1 - P(a > b): replicates that tie lean neither way
        p_pos, p_neg = d.prob_positive, d.prob_negative
        if p_pos >= 0.9:
            lean = f"; the bootstrap puts {a} ahead with probability {p_pos:.2f}"
        elif p_neg >= 0.9:
            lean = f"; the bootstrap puts {b} ahead with probability {p_neg:.2f}"
        else:
            lean = f"; neither is ahead with bootstrap probability 0.9 or more (P(<0) = {p_neg:.2f})"
        text = f"**{a} and {b} are not told apart** ({a} - {b} = {stat}: the 95% interval holds 0{lean})."
    if n == 1:
        text += " One seed: the interval counts the episodes only, not the spread between training seeds."
    if n < seeds_planned:
        text += f" {n} of {seeds_planned} seeds done: not the protocol's answer yet."
    return text


def bar_chart(rows: list[dict], cfg: ReproduceConfig, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = [*cfg.tasks, "average"]
    width = 0.8 / len(cfg.variants)
    fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(groups)), 3.8))
    for i, v in enumerate(cfg.variants):
        stats = [_stats(rows, None if g == "average" else g, v.name, len(cfg.tasks)) for g in groups]
        means = [s[0] if s else 0.0 for s in stats]
        stds = [s[1] if s else 0.0 for s in stats]
        ax.bar(np.arange(len(groups)) + (i - (len(cfg.variants) - 1) / 2) * width, means, width, yerr=stds,
               capsize=3, label=v.name)  # fmt: skip
    ax.set_xticks(np.arange(len(groups)), groups, rotation=20, ha="right")
    ax.set(ylabel="success (%)", ylim=(0, 105), title=f"{cfg.name} (mean +- std over seeds)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
