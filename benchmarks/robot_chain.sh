#!/usr/bin/env bash
# The stock-CLI chain on the simulated robot, at the demo run's budget (issue 23):
#   lerobot-record (x_metaworld_robot + x_metaworld_expert, EPISODES demos)
#   -> lerobot-ximitator-add-sim-poses (the simulator's object poses)
#   -> [point-cloud policies] lerobot-ximitator-depth-to-cloud (the cloud from the depth images)
#   -> lerobot-train -> lerobot-rollout (ROLLOUTS episodes, reset seeds 1000, 1001, ...)
# and prints the success rate from the robot's episode log.
# POLICY: x_dp3 or dp3 (RGB-D camera corner2 at 128x128, 1000 steps at batch 32, as scripts/main_job.sh), or
# x_act or act (RGB camera corner2 at IMAGE x IMAGE, no depth, the CPU-sized ACT of scripts/main_job.sh, 800 steps
# at batch 16). Results: benchmarks/results/robot_chain.txt (with the commands).
set -euo pipefail
cd "$(dirname "$0")/.."

POLICY=${POLICY:-x_dp3}
TASK=${TASK:-door-open-v3}
EPISODES=${EPISODES:-10}
ROLLOUTS=${ROLLOUTS:-20}
IMAGE=${IMAGE:-64}
OUT=${OUT:-outputs/robot_chain/${TASK}_${POLICY}}
BIN=.venv/bin
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=1

case "$POLICY" in
  x_dp3|dp3)
    ROBOT_OBS=(); STEPS=${STEPS:-1000}; BATCH=${BATCH:-32}
    POLICY_ARGS=(--policy.scheduler_warmup_steps=200) ;;
  x_act|act)
    ROBOT_OBS=(--robot.obs.depth=false --robot.obs.image_height="$IMAGE" --robot.obs.image_width="$IMAGE")
    STEPS=${STEPS:-800}; BATCH=${BATCH:-16}
    source scripts/act_cpu_args.sh; POLICY_ARGS=("${ACT_ARGS[@]}") ;;
  *) echo "POLICY must be x_dp3, dp3, x_act or act, got $POLICY" >&2; exit 2 ;;
esac
COMMON=(--dataset.episode_time_s=600 --dataset.reset_time_s=0 --dataset.fps=80 --dataset.push_to_hub=false
  --dataset.single_task="open the door" --play_sounds=false)

# Each stage is skipped when its output is there (a rerun resumes); the rollout always runs afresh.
mkdir -p "$OUT"
t0=$(date +%s)
[ -f "$OUT/rec/meta/info.json" ] || $BIN/lerobot-record --robot.type=x_metaworld_robot --robot.task="$TASK" --robot.seed=0 "${ROBOT_OBS[@]}" \
  --robot.log_dir="$OUT/record_log" --teleop.type=x_metaworld_expert --dataset.repo_id=local/rec \
  --dataset.root="$OUT/rec" --dataset.num_episodes="$EPISODES" --dataset.no_stamp=true "${COMMON[@]}" \
  > "$OUT/record.log" 2>&1
t1=$(date +%s)
[ -f "$OUT/poses/meta/info.json" ] || $BIN/lerobot-ximitator-add-sim-poses --repo_id=local/rec --root="$OUT/rec" --log_dir="$OUT/record_log" \
  --output.repo_id=local/poses --output.root="$OUT/poses" > "$OUT/poses.log" 2>&1
DATA=poses
[ "$POLICY" = act ] && DATA=rec  # LeRobot's ACT reads no poses (and would ask the robot for them)
if [[ $POLICY == *dp3 ]]; then
  [ -f "$OUT/cloud/meta/info.json" ] || $BIN/lerobot-ximitator-depth-to-cloud --repo_id=local/poses --root="$OUT/poses" --output.repo_id=local/cloud \
    --output.root="$OUT/cloud" --progress=false > "$OUT/cloud.log" 2>&1
  DATA=cloud
fi
t2=$(date +%s)
[ -f "$OUT/train/checkpoints/last/pretrained_model/config.json" ] || $BIN/lerobot-train --policy.type="$POLICY" --dataset.repo_id=local/$DATA --dataset.root="$OUT/$DATA" \
  --policy.device=cpu --policy.push_to_hub=false --steps="$STEPS" --batch_size="$BATCH" --save_freq="$STEPS" \
  --wandb.enable=false --output_dir="$OUT/train" "${POLICY_ARGS[@]}" > "$OUT/train.log" 2>&1
t3=$(date +%s)
rm -rf "$OUT/rollout_log" "$OUT/rollout"
$BIN/lerobot-rollout --robot.type=x_metaworld_robot --robot.task="$TASK" --robot.seed=1000 "${ROBOT_OBS[@]}" \
  --robot.log_dir="$OUT/rollout_log" --policy.path="$OUT/train/checkpoints/last/pretrained_model" \
  --strategy.type=episodic --strategy.reset_to_initial_position=false --dataset.repo_id=local/rollout_door \
  --dataset.root="$OUT/rollout" --dataset.num_episodes="$ROLLOUTS" --fps=80 --device=cpu "${COMMON[@]}" \
  > "$OUT/rollout.log" 2>&1
t4=$(date +%s)
$BIN/python - "$OUT" "$t0" "$t1" "$t2" "$t3" "$t4" <<'EOF'
import json, sys
from pathlib import Path
out, (t0, t1, t2, t3, t4) = Path(sys.argv[1]), map(int, sys.argv[2:])
eps = [json.loads(line) for line in (out / "rollout_log" / "episodes.jsonl").read_text().splitlines()]
eps = [e for e in eps if not e["rerecorded"]]
wins = "".join("1" if e["success"] else "0" for e in eps)
rec = [json.loads(line) for line in (out / "record_log" / "episodes.jsonl").read_text().splitlines()]
print(f"success: {wins.count('1')}/{len(eps)} ({100 * wins.count('1') / len(eps):.0f}%), per episode {wins} "
      f"(reset seeds {eps[0]['seed']}..{eps[-1]['seed']})")
print(f"demos: {sum(not e['rerecorded'] for e in rec)} kept of {len(rec)} expert attempts, "
      f"{sum(e['frames'] for e in rec if not e['rerecorded'])} frames")
print(f"wall: record {t1 - t0} s, poses/cloud {t2 - t1} s, train {t3 - t2} s, rollout {t4 - t3} s")
EOF
