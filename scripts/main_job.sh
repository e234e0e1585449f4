#!/usr/bin/env bash
# The demo run, end to end on a small built-in default, with the stock LeRobot command lines:
#   1. set up (scripts/setup.sh),
#   2. record MetaWorld expert demos with point clouds and object poses (lerobot-ximitator-record),
#   3. train x_dp3 (lerobot-train --policy.type=x_dp3),
#   4. evaluate it (lerobot-eval --env.type=x_metaworld), with eval videos,
#   5. pose diagnostics: per-step pose error curves vs the simulator's ground truth.
# Knobs (environment variables): POLICY (x_dp3, dp3, x_rise, rise, x_act or LeRobot's act), TASK, EPISODES, STEPS, BATCH,
# EVAL_EPISODES, OUT, OBS_PRESET (observation preset, the same for recording and evaluation: default, dp3 or
# dp3_exact; see docs/metaworld.md). The defaults are sized for 2 CPU cores (see docs/results.md, "The demo run", for the
# time and result); the measured results use OBS_PRESET=default.
# DEPTH=1 (point-cloud policies): record an RGB-D camera instead of the cloud (--obs.depth=true), make the cloud
# copy with lerobot-ximitator-depth-to-cloud, train on it, and evaluate with depth observations (docs/rgbd.md).
# x_rise / rise train at the CPU preset (--policy.preset=cpu: half-width sparse encoder, d 256, UNet (128, 256)).
# x_act / act record CAMERAS (video) at IMAGE x IMAGE pixels and train at ACT_ARGS: the CPU-sized ACT, the
# paper's chunking (H 48, K 8), lr 1e-4, and no ImageNet download (pretrained_backbone_weights=null).
set -euo pipefail
cd "$(dirname "$0")/.."

POLICY=${POLICY:-x_dp3}
TASK=${TASK:-door-open-v3}
EPISODES=${EPISODES:-10}
STEPS=${STEPS:-1000}
BATCH=${BATCH:-32}
EVAL_EPISODES=${EVAL_EPISODES:-10}
OBS_PRESET=${OBS_PRESET:-default}
DEPTH=${DEPTH:-0}
OUT=${OUT:-outputs/main_job/${TASK}_${POLICY}}
CAMERAS=${CAMERAS:-[corner2,gripperPOV]}
IMAGE=${IMAGE:-64}
source scripts/act_cpu_args.sh  # ACT_ARGS

case "$POLICY" in
  x_dp3|dp3)
    # DP3 uses no camera image: record without one (faster to record and to load); eval still renders videos.
    OBS_ARGS=(--obs.preset="$OBS_PRESET"); IMAGE_MODE=none
    POLICY_ARGS=(--policy.scheduler_warmup_steps=200) ;;
  x_rise|rise)
    OBS_ARGS=(--obs.preset="$OBS_PRESET"); IMAGE_MODE=none
    POLICY_ARGS=(--policy.preset=cpu --policy.scheduler_warmup_steps=200) ;;
  x_act|act)
    OBS_ARGS=(--obs.preset="$OBS_PRESET" --obs.cameras="$CAMERAS" --obs.image_height="$IMAGE" --obs.image_width="$IMAGE")
    IMAGE_MODE=video
    POLICY_ARGS=("${ACT_ARGS[@]}") ;;
  *) echo "POLICY must be x_dp3, dp3, x_rise, rise, x_act or act, got '$POLICY'" >&2; exit 2 ;;
esac
if [ "$DEPTH" = 1 ]; then
  case "$POLICY" in x_act|act) echo "DEPTH=1 is for the point-cloud policies, not $POLICY" >&2; exit 2 ;; esac
  OBS_ARGS+=(--obs.depth=true); IMAGE_MODE=video
fi
ENV_OBS_ARGS=("${OBS_ARGS[@]/--obs./--env.obs.}")

bash scripts/setup.sh
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
BIN=.venv/bin
# torch's threads: one per core that is free now (OMP_NUM_THREADS=N to choose). torch takes every core,
# and where another job holds one of them each of a training step's many small parallel regions waits
# for the thread that shares its core: beside one single-thread training, a 2-thread x_dp3 step took
# 15.7 s, a 1-thread one 0.92 s (benchmarks/results/threads_beside_a_job.txt)
if [ -z "${OMP_NUM_THREADS:-}" ]; then
  cores=$(nproc)
  read -r free OMP_NUM_THREADS _ < <($BIN/python scripts/parallel_cores.py "$cores")
  export OMP_NUM_THREADS
  echo "[main_job] torch on $OMP_NUM_THREADS thread(s): $cores cores, of which $free run in parallel now"
fi
start=$(date +%s)
mkdir -p "$OUT"

echo "== 1/4 recording $EPISODES demos of $TASK (${OBS_ARGS[*]})"
$BIN/lerobot-ximitator-record --task="$TASK" --num_episodes="$EPISODES" --seed=0 "${OBS_ARGS[@]}" \
  --dataset.repo_id="local/x_metaworld_${TASK}" --dataset.root="$OUT/dataset" \
  --dataset.image_mode="$IMAGE_MODE" --overwrite=true

DATA_ID="local/x_metaworld_${TASK}"; DATA_ROOT="$OUT/dataset"
if [ "$DEPTH" = 1 ]; then
  echo "== 1b/4 depth images -> point clouds (lerobot-ximitator-depth-to-cloud)"
  $BIN/lerobot-ximitator-depth-to-cloud --repo_id="$DATA_ID" --root="$OUT/dataset" --progress=false \
    --output.repo_id="${DATA_ID}_cloud" --output.root="$OUT/dataset_cloud" --overwrite=true
  DATA_ID="${DATA_ID}_cloud"; DATA_ROOT="$OUT/dataset_cloud"
fi

echo "== 2/4 training $POLICY for $STEPS steps (batch $BATCH)"
rm -rf "$OUT/train"
$BIN/lerobot-train --policy.type="$POLICY" \
  --dataset.repo_id="$DATA_ID" --dataset.root="$DATA_ROOT" \
  --output_dir="$OUT/train" --steps="$STEPS" --batch_size="$BATCH" --save_freq="$STEPS" \
  --log_freq=100 --num_workers=0 "${POLICY_ARGS[@]}" \
  --policy.device=cpu --policy.push_to_hub=false --wandb.enable=false
CKPT="$OUT/train/checkpoints/last/pretrained_model"

echo "== 3/4 evaluating with lerobot-eval ($EVAL_EPISODES episodes)"
rm -rf "$OUT/eval"
$BIN/lerobot-eval --policy.path="$CKPT" --policy.device=cpu \
  --env.type=x_metaworld --env.task="$TASK" "${ENV_OBS_ARGS[@]}" \
  --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=5 --output_dir="$OUT/eval"

rm -rf "$OUT/pose"
if [ "${POLICY#x_}" != "$POLICY" ]; then
  echo "== 4/4 pose diagnostics (2 episodes)"
  $BIN/lerobot-ximitator-pose-eval --policy.path="$CKPT" --policy.device=cpu \
    --env.type=x_metaworld --env.task="$TASK" "${ENV_OBS_ARGS[@]}" \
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
    print(f"pose plots:   {out / 'pose' / 'pose_errors.png'}, {out / 'pose' / 'pose_trajectories.png'}, {out / 'pose' / 'pose_chunks.png'}")
print(f"wall time:    {seconds / 60:.1f} min (including set-up)")
PY
