#!/usr/bin/env bash
# x_dp3 trained on labelled poses against x_dp3 trained on the simulator's poses, same demos, seeds and budget.
#   1. record RGB-D demos with a sticker on the object (lerobot-ximitator-record --obs.depth=true --sticker.enabled=true),
#   2. label them (lerobot-ximitator-label-poses --replace_existing=true, METHOD),
#   3. make the clouds of both (lerobot-ximitator-depth-to-cloud),
#   4. train x_dp3 on each (stock lerobot-train, the same seed), evaluate each (stock lerobot-eval, the same seeds).
# Knobs: TASK, CAMERA, H, W, EPISODES, STEPS, BATCH, EVAL_EPISODES, METHOD (marker | track), MAX_GAP, OUT.
# Writes $OUT/results.json (success of each, the labels' error) and prints it.
set -euo pipefail
cd "$(dirname "$0")/.."
TASK=${TASK:-door-open-v3}; CAMERA=${CAMERA:-corner2}; H=${H:-480}; W=${W:-640}
EPISODES=${EPISODES:-10}; STEPS=${STEPS:-1000}; BATCH=${BATCH:-32}; EVAL_EPISODES=${EVAL_EPISODES:-50}
METHOD=${METHOD:-track}; MAX_GAP=${MAX_GAP:-5}; OUT=${OUT:-outputs/labels_train/${TASK}_${METHOD}}
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
BIN=.venv/bin
OBS=(--obs.depth=true --obs.camera_name="$CAMERA" --obs.cameras="[$CAMERA]" --obs.image_height="$H" --obs.image_width="$W")
mkdir -p "$OUT"
echo "== record $EPISODES demos of $TASK"
$BIN/lerobot-ximitator-record --task="$TASK" --num_episodes="$EPISODES" --seed=0 "${OBS[@]}" --sticker.enabled=true \
  --dataset.repo_id=local/rgbd --dataset.root="$OUT/rgbd" --overwrite=true --progress=false
echo "== label ($METHOD)"
$BIN/lerobot-ximitator-label-poses --repo_id=local/rgbd --root="$OUT/rgbd" --method="$METHOD" --max_gap="$MAX_GAP" \
  --replace_existing=true --output.repo_id=local/labelled --output.root="$OUT/labelled" --overwrite=true \
  --report_dir="$OUT/labels_report" --progress=false
for kind in rgbd labelled; do
  echo "== clouds, train, eval: $kind"
  $BIN/lerobot-ximitator-depth-to-cloud --repo_id="local/$kind" --root="$OUT/$kind" --output.repo_id="local/${kind}_cloud" \
    --output.root="$OUT/${kind}_cloud" --overwrite=true --progress=false
  rm -rf "$OUT/train_$kind" "$OUT/eval_$kind"
  $BIN/lerobot-train --policy.type=x_dp3 --dataset.repo_id="local/${kind}_cloud" --dataset.root="$OUT/${kind}_cloud" \
    --output_dir="$OUT/train_$kind" --steps="$STEPS" --batch_size="$BATCH" --save_freq="$STEPS" --log_freq=100 \
    --num_workers=0 --seed=1000 --policy.scheduler_warmup_steps=200 --policy.device=cpu --policy.push_to_hub=false \
    --wandb.enable=false
  $BIN/lerobot-eval --policy.path="$OUT/train_$kind/checkpoints/last/pretrained_model" --policy.device=cpu \
    --env.type=x_metaworld --env.task="$TASK" "${OBS[@]/--obs./--env.obs.}" --eval.n_episodes="$EVAL_EPISODES" \
    --eval.batch_size=5 --seed=1000 --output_dir="$OUT/eval_$kind"
done
$BIN/python - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
report = json.loads((out / "labels_report" / "report.json").read_text())
res = {kind: json.loads((out / f"eval_{kind}" / "eval_info.json").read_text())["overall"]["pc_success"]
       for kind in ("rgbd", "labelled")}
res = {"success_true_poses": res["rgbd"], "success_labelled_poses": res["labelled"],
       "label_errors_all_frames": report.get("errors_vs_existing"),
       "label_errors_measured_frames": report.get("errors_vs_existing_measured")}
(out / "results.json").write_text(json.dumps(res, indent=1))
print(json.dumps(res, indent=1))
PY
