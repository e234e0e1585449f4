#!/usr/bin/env bash
# The main job, end to end on a small built-in default, with the stock LeRobot command lines:
#   1. set up (scripts/setup.sh),
#   2. record MetaWorld expert demos with point clouds and object poses (lerobot-ximitator-record),
#   3. train x_dp3 (lerobot-train --policy.type=x_dp3),
#   4. evaluate it (lerobot-eval --env.type=x_metaworld), with eval videos,
#   5. pose diagnostics: per-step pose error curves vs the simulator's ground truth.
# Knobs (environment variables): POLICY (x_dp3 or dp3), TASK, EPISODES, STEPS, BATCH, EVAL_EPISODES, OUT,
# OBS_PRESET (observation preset, the same for recording and evaluation: default, dp3 or dp3_exact; see
# docs/metaworld.md). The defaults are sized for 2 CPU cores (see README, "Main job", for the time and result);
# the measured results use OBS_PRESET=default.
set -euo pipefail
cd "$(dirname "$0")/.."

POLICY=${POLICY:-x_dp3}
TASK=${TASK:-reach-v3}
EPISODES=${EPISODES:-10}
STEPS=${STEPS:-3000}
BATCH=${BATCH:-32}
EVAL_EPISODES=${EVAL_EPISODES:-10}
OBS_PRESET=${OBS_PRESET:-default}
OUT=${OUT:-outputs/main_job/${TASK}_${POLICY}}

bash scripts/setup.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
BIN=.venv/bin
start=$(date +%s)
mkdir -p "$OUT"

echo "== 1/4 recording $EPISODES demos of $TASK (observation preset $OBS_PRESET)"
# DP3 uses no camera image: record without one (faster to record and to load); eval still renders videos.
$BIN/lerobot-ximitator-record --task="$TASK" --num_episodes="$EPISODES" --seed=0 --obs.preset="$OBS_PRESET" \
  --dataset.repo_id="local/x_metaworld_${TASK}" --dataset.root="$OUT/dataset" \
  --dataset.image_mode=none --overwrite=true

echo "== 2/4 training $POLICY for $STEPS steps (batch $BATCH)"
rm -rf "$OUT/train"
$BIN/lerobot-train --policy.type="$POLICY" \
  --dataset.repo_id="local/x_metaworld_${TASK}" --dataset.root="$OUT/dataset" \
  --output_dir="$OUT/train" --steps="$STEPS" --batch_size="$BATCH" --save_freq="$STEPS" \
  --log_freq=100 --num_workers=0 --policy.scheduler_warmup_steps=200 \
  --policy.device=cpu --policy.push_to_hub=false --wandb.enable=false
CKPT="$OUT/train/checkpoints/last/pretrained_model"

echo "== 3/4 evaluating with lerobot-eval ($EVAL_EPISODES episodes)"
rm -rf "$OUT/eval"
$BIN/lerobot-eval --policy.path="$CKPT" --policy.device=cpu \
  --env.type=x_metaworld --env.task="$TASK" --env.obs.preset="$OBS_PRESET" \
  --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=5 --output_dir="$OUT/eval"

rm -rf "$OUT/pose"
if [ "$POLICY" != "dp3" ]; then
  echo "== 4/4 pose diagnostics (2 episodes)"
  $BIN/lerobot-ximitator-pose-eval --policy.path="$CKPT" --policy.device=cpu \
    --env.type=x_metaworld --env.task="$TASK" --env.obs.preset="$OBS_PRESET" \
    --eval.n_episodes=2 --eval.batch_size=2 --output_dir="$OUT/pose"
fi

end=$(date +%s)
$BIN/python - "$OUT" "$((end - start))" <<'PY'
import json, sys
from pathlib import Path
out, seconds = Path(sys.argv[1]), int(sys.argv[2])
overall = json.loads((out / "eval" / "eval_info.json").read_text())["overall"]
print(f"\nsuccess rate: {overall['pc_success']:.1f}% over {overall['n_episodes']} episodes ({overall['eval_ep_s']:.1f} s per episode)")
print(f"eval videos:  {out / 'eval' / 'videos'}")
if (out / "pose").exists():
    print(f"pose plots:   {out / 'pose' / 'pose_errors.png'}, {out / 'pose' / 'pose_trajectories.png'}")
print(f"wall time:    {seconds / 60:.1f} min (including set-up)")
PY
