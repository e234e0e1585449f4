#!/usr/bin/env bash
# Set up everything lerobot-ximitator needs on a fresh machine (Debian, 2 CPUs, no GPU):
# FFmpeg shared libraries (video decoding) and Mesa EGL (offscreen MuJoCo rendering) from Debian,
# Python 3.12 (LeRobot 0.6.1 needs >= 3.12; pyenv provides it here), and a virtual environment
# .venv with the package and its test tools. Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
for lib in libavcodec.so libEGL.so.1 libGL.so.1; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || need_apt+=("$lib")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "[setup] installing Debian packages ffmpeg libegl1 libgl1 (missing: ${need_apt[*]})"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq ffmpeg libegl1 libgl1 >/dev/null
fi

PY=""
for cand in python3.12 "$(command -v pyenv >/dev/null && pyenv root)/versions/3.12.1/bin/python3.12"; do
  if [ -n "$cand" ] && command -v "$cand" >/dev/null 2>&1; then PY="$cand"; break; fi
done
if [ -z "$PY" ]; then
  echo "[setup] Python 3.12 not found: install it (e.g. 'pyenv install 3.12') and re-run" >&2
  exit 1
fi

if [ ! -x .venv/bin/python ]; then
  echo "[setup] creating .venv with $($PY --version)"
  "$PY" -m venv .venv
  .venv/bin/pip install -q --upgrade pip
fi
if ! .venv/bin/python -c "import lerobot_ximitator, pytest" >/dev/null 2>&1 \
   || [ pyproject.toml -nt .venv/.installed ]; then
  echo "[setup] installing lerobot_policy_ximitator and its dependencies (LeRobot 0.6.1, torch 2.11: several GB on first run)"
  # uv resolves to the same versions as pip (checked: identical freeze) and installs the ~7 GB in about
  # 40 s where pip takes about 200 s here; pip stays the fallback if uv cannot be installed or fails.
  # --compile-bytecode writes the .pyc files as pip does: uv leaves them out by default, and where
  # PYTHONDONTWRITEBYTECODE is set (as on these machines) Python never writes them either, so every
  # process then compiles torch and LeRobot from source: `import lerobot.scripts.lerobot_train` took
  # 20 s instead of 10 (benchmarks/results/test_suite_time.txt)
  if .venv/bin/pip install -q uv && .venv/bin/uv pip install -q --compile-bytecode --python .venv/bin/python -e ".[dev]"; then
    :
  else
    echo "[setup] uv failed; installing with pip"
    .venv/bin/pip install -q -e ".[dev]"
  fi
  touch .venv/.installed
fi
echo "[setup] ready: $(.venv/bin/python -c 'import lerobot, torch; print("lerobot", lerobot.__version__, "torch", torch.__version__)')"
