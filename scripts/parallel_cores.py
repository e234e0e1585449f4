"""How many of this machine's cores really run at once: prints that number (a float), the whole number
of workers or threads it makes (rounded, between 1 and ``n``) and the CPU's name.

``nproc`` counts the cores a process may be scheduled on, not the ones it gets: a machine whose two
virtual cores share one physical core, or whose container has a CPU quota of one core, answers 2 and
then runs two busy processes at half speed each. ``scripts/test.sh`` sizes its pytest workers by this
measurement: the same fixed busy loop, timed alone and then in ``n`` processes at once; the effective
core count is ``n * alone / together`` (about ``n`` when the cores are real, about 1 when they are not).

    python scripts/parallel_cores.py 2   # -> "1.97 2 AMD EPYC"
"""

from __future__ import annotations

import multiprocessing as mp
import platform
import sys
import time


def _busy(n: int = 3_000_000) -> float:
    start = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - start


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def whole(parallel: float, n: int) -> int:
    """The worker (or thread) count for ``parallel`` cores running at once: rounded, within [1, n]."""
    return min(n, max(1, int(parallel + 0.5)))


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else mp.cpu_count()
    if n <= 1:
        print(f"1.00 1 {_cpu_name()}")
        return
    _busy(300_000)  # warm up
    alone = min(_busy() for _ in range(3))
    with mp.get_context("fork").Pool(n) as pool:
        pool.map(_busy, [300_000] * n)  # the pool's processes are up before the timed runs
        # the best of three: a moment's disturbance (another job's burst, the page cache flushing after
        # an install) only ever slows a run, and one such run had made an idle 2-core machine read 1.43
        # and the suite take one worker (2.20 in the next run: benchmarks/results/test_suite_time.txt)
        together = float("inf")
        for _ in range(3):
            start = time.perf_counter()
            pool.map(_busy, [3_000_000] * n, chunksize=1)
            together = min(together, time.perf_counter() - start)
    parallel = n * alone / together
    print(f"{parallel:.2f} {whole(parallel, n)} {_cpu_name()}")


if __name__ == "__main__":
    main()
