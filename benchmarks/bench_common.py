"""Shared by the benchmarks: interleaved timing, and what a results file records about the run
(the machine, its load, the exact command)."""

from __future__ import annotations

import os
import platform
import shlex
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import lerobot
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]


def machine() -> str:
    """CPU model, core and torch thread counts, torch / lerobot / python versions."""
    model = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{model}; os.cpu_count()={os.cpu_count()}, torch threads={torch.get_num_threads()}; "
        f"torch {torch.__version__}, lerobot {getattr(lerobot, '__version__', '?')}, python {platform.python_version()}"
    )


def loadavg() -> str:
    """The 1/5/15-minute load averages ("?" where the OS does not say)."""
    try:
        return "/".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def command() -> str:
    """The command line that reproduces this run, relative to the repository root."""
    exe = Path(sys.executable)
    exe_str = str(exe.relative_to(REPO)) if exe.is_relative_to(REPO) else str(exe)
    script = Path(sys.argv[0]).resolve()
    script_str = str(script.relative_to(REPO)) if script.is_relative_to(REPO) else str(script)
    return f"cd {REPO} && {shlex.join([exe_str, script_str, *sys.argv[1:]])}"


def interleaved_times(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, list[float]]:
    """Seconds per call of each fn, calls interleaved A B, B A, A B, ...

    The order flips every repeat so neither variant always runs first after the other, and machine
    noise hits both alike.
    """
    times: dict[str, list[float]] = {name: [] for name in fns}
    order = list(fns)
    for rep in range(repeats):
        for name in order if rep % 2 == 0 else reversed(order):
            t0 = time.perf_counter()
            fns[name]()
            times[name].append(time.perf_counter() - t0)
    return times


@dataclass(frozen=True)
class Timing:
    """Median and min seconds of repeated calls."""

    median: float
    min: float

    def __mul__(self, k: float) -> Timing:
        return Timing(self.median * k, self.min * k)


def interleaved(fns: dict[str, Callable[[], object]], repeats: int, warmup: int) -> dict[str, Timing]:
    """Median and min seconds per call of each fn, calls interleaved A B, B A, A B, ...

    The order flips every repeat so neither policy always runs first after the other.
    """
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times = interleaved_times(fns, repeats)
    return {name: Timing(statistics.median(ts), min(ts)) for name, ts in times.items()}


def count(module: torch.nn.Module) -> int:
    """Number of parameters."""
    return sum(p.numel() for p in module.parameters())


def loader_pass(
    dataset: torch.utils.data.Dataset, batch_size: int, num_batches: int, seed: int
) -> Callable[[], None]:
    """One pass over ``num_batches`` shuffled batches of a 0-worker DataLoader (the same seeded order every pass)."""

    def load() -> None:
        loader = torch.utils.data.DataLoader(
            dataset,
            batch_size=batch_size,
            shuffle=True,
            num_workers=0,
            generator=torch.Generator().manual_seed(seed),
        )
        it = iter(loader)
        for _ in range(num_batches):
            next(it)

    return load


def verdict(ratio: float, goal: float) -> str:
    """PASS, or MISS with how far over the goal."""
    return "PASS" if ratio <= goal else f"MISS (+{(ratio / goal - 1) * 100:.1f}% over goal)"


def verdict_at_least(ratio: float, goal: float) -> str:
    """PASS, or MISS with how far under the goal (for rates, where higher is better)."""
    return "PASS" if ratio >= goal else f"MISS ({(ratio / goal - 1) * 100:.1f}% under goal)"


class RatioTable:
    """The rows of a results table: metric, base, X- policy, ratio of medians, ratio of mins, goal, verdict."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, ...]] = []

    def add(
        self, metric: str, base, ours, fmt: str, goal: float | None = None, at_least: bool = False
    ) -> None:
        """base, ours: a number, a (median, min) pair, or an object with ``median`` and ``min``.

        The verdict compares the ratio of medians ours / base with ``goal``: at most (times, sizes) or,
        with ``at_least``, at least (rates).
        """

        def pair(x) -> tuple[float, float]:
            if hasattr(x, "median"):
                return x.median, x.min
            return tuple(x) if isinstance(x, tuple) else (x, x)

        (a, a_min), (b, b_min) = pair(base), pair(ours)
        ratio = b / a
        goal_text = "(info)" if goal is None else (f">= {goal}x" if at_least else f"<= {goal}x")
        result = "" if goal is None else (verdict_at_least if at_least else verdict)(ratio, goal)
        self.rows.append(
            (
                metric,
                fmt.format(a),
                fmt.format(b),
                f"{ratio:.3f}x",
                f"{b_min / a_min:.3f}x",
                goal_text,
                result,
            )
        )


def report(lines: list[str], out: Path | None) -> None:
    """Print a results file's lines, and write them to ``out`` (unless None)."""
    text = "\n".join(lines) + "\n"
    print("\n" + text)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(f"written to {out}")


def render_table(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> list[str]:
    """Aligned text lines: first column left-aligned, the last as is, the others right-aligned."""
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    return [
        "  ".join(
            c.ljust(w) if i == 0 else c.rjust(w) if i < len(header) - 1 else c
            for i, (c, w) in enumerate(zip(r, widths, strict=True))
        ).rstrip()
        for r in [header, *rows]
    ]


# --------------------------------------------------------------------------------------------
# Time to action and the episode loop (issue 12: the pose branch off the action's critical path)
# --------------------------------------------------------------------------------------------


def settle(policy: torch.nn.Module) -> None:
    """Wait for an X- policy's pose branch still running in the background (no-op for a base policy)."""
    interaction = getattr(policy, "interaction", None)
    if interaction is not None:
        interaction.settle()


def prepare_eval(policy: torch.nn.Module) -> None:
    """Eval mode, reset; an X- policy gets a full history of N executed (zero) steps: the steady state
    of an episode, where every chunk has a past (has_past=True)."""
    policy.eval()
    policy.reset()
    interaction = getattr(policy, "interaction", None)
    if interaction is not None:
        n = interaction.config.n_cond_steps
        interaction.history.append(
            torch.zeros(1, n, interaction.action_dim), torch.zeros(1, n, interaction.pose_dim)
        )


def time_to_action(
    policies: dict[str, torch.nn.Module], obs: dict[str, torch.Tensor], repeats: int, warmup: int = 2
) -> dict[str, list[float]]:
    """Seconds from observation in to first action out, at a chunk boundary, interleaved.

    Each timed call is a ``select_action`` that predicts a new chunk, with the X- policies' history
    full (condition tokens / projections both ways) and the previous chunk's pose branch finished,
    as it is after K environment steps. The pose branch the timed call starts is collected after
    the timer stops, so it never overlaps another timing. The K - 1 calls between boundaries only
    pop the action queue and are not timed.
    """
    steps_per_chunk = {n: p.config.n_action_steps for n, p in policies.items()}
    for name, policy in policies.items():
        policy.eval().reset()
        history = getattr(policy.config, "interaction", None)
        fill = -(-history.n_cond_steps // steps_per_chunk[name]) if history else 1  # chunks to fill it
        for _ in range(fill * steps_per_chunk[name]):
            policy.select_action(obs)
        settle(policy)

    def boundary(name: str) -> tuple[Callable[[], None], Callable[[], None]]:
        policy, k = policies[name], steps_per_chunk[name]

        def timed_call() -> None:
            policy.select_action(obs)

        def rest_of_chunk() -> None:
            settle(policy)
            for _ in range(k - 1):
                policy.select_action(obs)
            settle(policy)

        return timed_call, rest_of_chunk

    calls = {name: boundary(name) for name in policies}
    times: dict[str, list[float]] = {name: [] for name in policies}
    order = list(policies)
    for rep in range(warmup + repeats):
        for name in order if rep % 2 == 0 else reversed(order):
            timed_call, rest_of_chunk = calls[name]
            t0 = time.perf_counter()
            timed_call()
            elapsed = time.perf_counter() - t0
            rest_of_chunk()
            if rep >= warmup:
                times[name].append(elapsed)
    return times


def _drive_actions(steps: int, shape: tuple[int, ...], seed: int) -> np.ndarray:
    """(steps, *shape) smooth random actions in [-1, 1]: a random walk, clipped."""
    rng = np.random.default_rng(seed)
    return np.clip(np.cumsum(rng.normal(0.0, 0.15, (steps, *shape)), axis=0), -1, 1).astype(np.float32)


def episode_loop(
    policies: dict[str, torch.nn.Module],
    env_cfg,
    to_batch: Callable[[dict], dict[str, torch.Tensor]],
    episodes: int,
    steps: int,
    seed: int = 0,
) -> dict[str, dict[str, float]]:
    """The steady-state rate of a real episode loop: observation -> select_action -> env.step.

    The policies play the same ``episodes`` (env seeds) in turn, interleaved (A B, B A, ...), on one
    ``env_cfg`` env (LeRobot's vector env of 1). The rate counts from the second chunk on (the
    first chunk of an episode has no past and warms caches). An X- policy's pose branch runs
    while the env steps, as in lerobot-eval.

    Every policy's action is computed and waited for, but the env is stepped with the same
    smooth random action sequence for every policy (seeded per episode): with untrained weights
    each policy would drive the arm along its own path, and MetaWorld's step cost depends on the
    path (contacts, what the camera sees) by more than the difference being measured.

    Returns, per policy: ``steps_per_s`` (steps after the first chunk / their wall time),
    ``boundary_ms`` (median select_action time at the chunk boundaries with a past) and
    ``other_ms`` (median time of every other step: env step, observation, queue pop).
    """
    env = next(iter(env_cfg.create_envs(n_envs=1).values()))[0]
    stats: dict[str, dict[str, list[float]]] = {
        n: {"rate": [], "boundary": [], "other": []} for n in policies
    }
    order = list(policies)
    try:
        for episode in range(episodes):
            for name in order if episode % 2 == 0 else reversed(order):
                policy = policies[name].eval()
                k = policy.config.n_action_steps
                history = getattr(policy.config, "interaction", None)
                first_with_past = -(-history.n_cond_steps // k) * k if history else k
                obs, _ = env.reset(seed=[seed + episode])
                policy.reset()
                torch.manual_seed(seed + episode)
                drive = _drive_actions(steps, env.action_space.shape, seed + episode)
                start = None
                for t in range(steps):
                    if t == k:
                        start = time.perf_counter()
                    t0 = time.perf_counter()
                    with torch.no_grad():
                        action = policy.select_action(to_batch(obs))
                    action = action.cpu()  # waits for the device, as lerobot-eval does
                    t1 = time.perf_counter()
                    obs, *_ = env.step(drive[t])
                    t2 = time.perf_counter()
                    if t % k == 0 and t >= first_with_past:
                        stats[name]["boundary"].append(t1 - t0)
                    elif t % k != 0:
                        stats[name]["other"].append(t2 - t0)
                settle(policy)
                stats[name]["rate"].append((steps - k) / (time.perf_counter() - start))
    finally:
        env.close()
    return {
        name: {
            "steps_per_s": statistics.median(s["rate"]),
            "boundary_ms": statistics.median(s["boundary"]) * 1e3,
            "other_ms": statistics.median(s["other"]) * 1e3,
        }
        for name, s in stats.items()
    }
