#!/usr/bin/env bash
# Set up (if needed) and run the test suite, offline, rendering MuJoCo on the CPU.
# The tests run in parallel workers (pytest-xdist), one per core that really runs in parallel, up to 4
# (TEST_WORKERS=N to choose, TEST_WORKERS=0 for one process), each torch on one intra-op thread: most
# of the suite's time is starting lerobot-train / lerobot-eval processes, which use one core each,
# and two torch pools on two cores run several times slower than their sum.
# --dist loadfile keeps each test file on one worker, so that a file's recordings and checkpoints
# (module-scoped fixtures) are made once, not once per worker. Each worker runs the tests' lerobot*
# commands through a fork server (tests/zygote.py) that has imported torch and LeRobot once;
# TEST_FORK_SERVER=0 starts each as a fresh process instead.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"
# nproc counts the cores this process may use, but answers OMP_NUM_THREADS when that is set (GNU
# coreutils), and it was just set to 1: ask it without, or every run gets a single worker
cores=$(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc)
# and a core nproc counts may not run in parallel (two virtual cores on one physical one, a container's
# CPU quota): one worker per core that does, measured with a busy loop (scripts/parallel_cores.py)
read -r parallel measured cpu < <(.venv/bin/python scripts/parallel_cores.py "$cores")
workers=${TEST_WORKERS:-$((measured < 4 ? measured : 4))}
# the whole suite unless the arguments name test files or folders (bash scripts/test.sh tests/test_pose.py)
targets=(tests)
for arg in "$@"; do [[ "$arg" != -* && -e "${arg%%::*}" ]] && targets=(); done
summary="[test] $workers pytest workers: $cores cores, of which $parallel run in parallel ($cpu)"
echo "$summary"
start=$SECONDS
status=0
.venv/bin/python -m pytest -q -n "$workers" --dist loadfile --durations=25 "${targets[@]}" "$@" || status=$?
echo "$summary; pytest took $((SECONDS - start)) s"  # again at the end, where a log's tail shows it
exit $status
