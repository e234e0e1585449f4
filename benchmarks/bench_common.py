"""Shared by the benchmarks: interleaved timing, and what a results file records about the run
(the machine, its load, the exact command)."""

from __future__ import annotations

import os
import platform
import shlex
import sys
import time
from collections.abc import Callable
from pathlib import Path

import lerobot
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
