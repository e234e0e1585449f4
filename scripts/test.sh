#!/usr/bin/env bash
# Set up (if needed) and run the test suite, offline, rendering MuJoCo on the CPU.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
exec .venv/bin/python -m pytest -q --durations=25 tests "$@"
