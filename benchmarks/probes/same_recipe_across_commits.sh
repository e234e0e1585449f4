#!/usr/bin/env bash
# Does a reused cell (runner `reuse`) stand for the same recipe when it was trained at another commit?
# Records the same demos with two checkouts of this repository and trains the same policy for a few
# steps with each (same seed, one thread, the runner's arguments), then compares the datasets' values
# and the two trainings' per-step losses and final weights (benchmarks/probes/compare_trainings.py).
#   bash benchmarks/probes/same_recipe_across_commits.sh OLD_TREE NEW_TREE TASK SEED POLICY OUT [ARGS...]
# Each tree needs only its src/; both run with this checkout's .venv (PYTHONPATH puts the tree's src first).
set -euo pipefail
OLD=$1 NEW=$2 TASK=$3 SEED=$4 POLICY=$5 OUT=$6; shift 6
PY=$(pwd)/.venv/bin
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 MUJOCO_GL=egl HF_HUB_OFFLINE=1
mkdir -p "$OUT"
for side in old new; do
  tree=$OLD; [ "$side" = new ] && tree=$NEW
  mkdir -p "$OUT/$side"
  (cd "$tree" && PYTHONPATH=$tree/src "$PY/lerobot-ximitator-record" --env=metaworld --task="$TASK" --num_episodes=10 \
     --seed="$SEED" --dataset.repo_id=local/"$TASK"_seed"$SEED" --dataset.root="$OUT/$side/data" --dataset.image_mode=none \
     --progress=false --overwrite=true --obs.num_points=512 > "$OUT/$side/record.log" 2>&1)
  (cd "$tree" && PYTHONPATH=$tree/src "$PY/lerobot-train" --policy.type="$POLICY" --dataset.repo_id=local/"$TASK"_seed"$SEED" \
     --dataset.root="$OUT/$side/data" --output_dir="$OUT/$side/train" --steps=30 --batch_size=32 --save_freq=30 \
     --seed="$SEED" --num_workers=0 --policy.device=cpu --policy.push_to_hub=false --wandb.enable=false \
     --policy.scheduler_warmup_steps=200 --log_freq=1 "$@" > "$OUT/$side/train.log" 2>&1)
  echo "$side: $(git -C "$tree" rev-parse --short HEAD)$(git -C "$tree" diff --quiet HEAD -- src || echo -dirty)"
done
"$PY/python" "$(dirname "$0")/compare_trainings.py" "$OUT/old" "$OUT/new"
