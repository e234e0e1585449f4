#!/usr/bin/env bash
# x_act against LeRobot's act on ALOHA transfer-cube, in LeRobot's own --env.type=aloha, on the same demos:
#   1. record EPISODES scripted-expert demos in LeRobot's aloha layout with the cube's pose, in chunks of
#      CHUNK episodes (each chunk is installed whole, so a stopped run keeps the chunks it finished),
#   2. merge the chunks (stock lerobot-edit-dataset --operation.type=merge),
#   3. train act and x_act on it (stock lerobot-train, the same seed, steps and batch),
#   4. evaluate each in stock lerobot-eval --env.type=aloha (the same EVAL_EPISODES seeds, from 100000:
#      no demo used those).
# Every stage that finished is skipped when the script runs again.
# Knobs: EPISODES, CHUNK, STEPS, BATCH, EVAL_EPISODES, EVAL_LENGTH (LeRobot's 400), DEVICE, OUT, LOG_FREQ (training log
# lines, with each step's time), ARGS (policy flags for both, split on spaces; default: the CPU-sized ACT of
# scripts/act_cpu_args.sh; on a GPU pass the config files instead: CONFIG=1 uses
# configs/train/{act,x_act}_aloha_transfer_cube.json). Writes $OUT/results.json and prints it.
# The CPU cost at tiny size (benchmarks/results/aloha_cost.txt):
#   EPISODES=2 CHUNK=2 STEPS=20 LOG_FREQ=5 EVAL_EPISODES=1 OUT=/tmp/aloha_cost bash benchmarks/aloha_compare.sh
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=${EPISODES:-50}; CHUNK=${CHUNK:-10}; STEPS=${STEPS:-2000}; BATCH=${BATCH:-8}
EVAL_EPISODES=${EVAL_EPISODES:-50}; EVAL_LENGTH=${EVAL_LENGTH:-400}; DEVICE=${DEVICE:-cpu}; OUT=${OUT:-outputs/aloha_compare}; CONFIG=${CONFIG:-0}
LOG_FREQ=${LOG_FREQ:-200}
TASK=AlohaTransferCube-v0
export HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1} MUJOCO_GL=${MUJOCO_GL:-egl}
BIN=.venv/bin
# shellcheck source=../scripts/act_cpu_args.sh
source scripts/act_cpu_args.sh
if [[ -n "${ARGS:-}" ]]; then read -r -a ACT_ARGS <<< "$ARGS"; fi
mkdir -p "$OUT"
chunks=()
for ((k = 0; k * CHUNK < EPISODES; k++)); do
  root="$OUT/demos_$k"
  chunks+=("$root")
  if [[ -f "$root/meta/info.json" ]]; then continue; fi
  echo "== record demos chunk $k (seeds from $((k * 1000)))"
  $BIN/lerobot-ximitator-record --env=lerobot_aloha --task="$TASK" --num_episodes="$CHUNK" --seed=$((k * 1000)) \
    --dataset.repo_id="local/aloha_demos_$k" --dataset.root="$root" --dataset.vcodec=h264 --progress=false
done
if [[ ! -f "$OUT/demos/meta/info.json" ]]; then
  echo "== merge ${#chunks[@]} chunks"
  ids=$(for ((k = 0; k < ${#chunks[@]}; k++)); do printf 'local/aloha_demos_%d,' "$k"; done)
  roots=$(IFS=,; echo "${chunks[*]}")
  $BIN/lerobot-edit-dataset --repo_id=local/aloha_demos --new_repo_id=local/aloha_demos --new_root="$OUT/demos" \
    --operation.type=merge --operation.repo_ids="[${ids%,}]" --operation.roots="[$roots]"
fi
for policy in act x_act; do
  ckpt="$OUT/train_$policy/checkpoints/last/pretrained_model"
  if [[ ! -f "$ckpt/model.safetensors" ]]; then
    rm -rf "$OUT/train_$policy"
    if [[ "$CONFIG" == 1 ]]; then
      flags=(--config_path="configs/train/${policy}_aloha_transfer_cube.json")
    else
      flags=(--policy.type="$policy" "${ACT_ARGS[@]}" --policy.push_to_hub=false --wandb.enable=false --seed=1000)
    fi
    echo "== train $policy"
    $BIN/lerobot-train "${flags[@]}" --dataset.repo_id=local/aloha_demos --dataset.root="$OUT/demos" \
      --output_dir="$OUT/train_$policy" --steps="$STEPS" --batch_size="$BATCH" --save_freq="$STEPS" \
      --log_freq="$LOG_FREQ" --policy.device="$DEVICE" --num_workers=0
  fi
  if [[ ! -f "$OUT/eval_$policy/eval_info.json" ]]; then
    echo "== eval $policy"
    $BIN/lerobot-eval --policy.path="$ckpt" --policy.device="$DEVICE" --env.type=aloha --env.task="$TASK" \
      --env.episode_length="$EVAL_LENGTH" --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=1 --seed=100000 --output_dir="$OUT/eval_$policy"
  fi
done
$BIN/python - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
results = {p: json.loads((out / f"eval_{p}" / "eval_info.json").read_text())["overall"] for p in ("act", "x_act")}
summary = {p: {"pc_success": r["pc_success"], "n_episodes": r["n_episodes"]} for p, r in results.items()}
(out / "results.json").write_text(json.dumps(summary, indent=2))
print(json.dumps(summary, indent=2))
PY
