#!/usr/bin/env bash
# x_dp3 trained on labelled poses against x_dp3 trained on the simulator's poses: the same demos, clouds,
# seeds and budget; only the observation.object_pose column differs.
#   1. record RGB-D demos with a sticker on the object (lerobot-ximitator-record --obs.depth=true
#      --sticker.enabled=true, H x W) and label them (lerobot-ximitator-label-poses, METHOD,
#      --drop_refused=true: an episode whose track is lost for longer than MAX_GAP frames is left out),
#   2. record the same demos (same seed: the same expert trajectories) as the training recording, with the
#      env's default point clouds, and check that its true poses are the RGB-D recording's, frame by frame,
#   3. both arms get the episodes the labeller kept: the training recording without the dropped ones
#      (LeRobot's delete_episodes) is the true-pose arm; the labelled arm is that copy with its true poses
#      removed (LeRobot's remove_feature) and the labels added (add_object_pose), as a user adds labels to a
#      recording that has none,
#   4. train x_dp3 on each (stock lerobot-train, the same seed) and evaluate each (stock lerobot-eval, the
#      same env seeds).
# Each stage is skipped when its output exists, so a stopped run resumes (rm -rf $OUT to start over).
# Knobs: ENV (fetch | metaworld), TASK, H, W, EPISODES, STEPS, BATCH, WARMUP, EVAL_EPISODES, EVAL_BATCH,
# METHOD (marker | track), MAX_GAP, OUT. The defaults are the cpu_fetch protocol's (Fetch push, 20 demos,
# 1500 steps at batch 32), seed 0.
# Writes $OUT/results.json (success of each, per episode, and the labels' error) and prints it.
set -euo pipefail
cd "$(dirname "$0")/.."
ENV=${ENV:-fetch}; TASK=${TASK:-push}; H=${H:-480}; W=${W:-640}
EPISODES=${EPISODES:-20}; STEPS=${STEPS:-1500}; BATCH=${BATCH:-32}; WARMUP=${WARMUP:-100}
EVAL_EPISODES=${EVAL_EPISODES:-50}; EVAL_BATCH=${EVAL_BATCH:-10}
METHOD=${METHOD:-track}; MAX_GAP=${MAX_GAP:-5}; OUT=${OUT:-outputs/labels_train/${ENV}_${TASK}_${METHOD}}
export HF_HUB_OFFLINE=1 MUJOCO_GL=egl
BIN=.venv/bin
ENV_TYPE=x_$ENV
mkdir -p "$OUT"

if [ ! -f "$OUT/rgbd/meta/info.json" ]; then
  echo "== record $EPISODES RGB-D demos of $ENV $TASK (${W}x${H}, sticker)"
  $BIN/lerobot-ximitator-record --env="$ENV" --task="$TASK" --num_episodes="$EPISODES" --seed=0 --obs.depth=true \
    --obs.image_height="$H" --obs.image_width="$W" --sticker.enabled=true \
    --dataset.repo_id=local/rgbd --dataset.root="$OUT/rgbd" --overwrite=true --progress=false
fi
if [ ! -f "$OUT/labels_report/report.json" ] || [ ! -f "$OUT/labelled_rgbd/meta/info.json" ]; then
  echo "== label ($METHOD)"
  $BIN/lerobot-ximitator-label-poses --repo_id=local/rgbd --root="$OUT/rgbd" --method="$METHOD" --max_gap="$MAX_GAP" \
    --replace_existing=true --drop_refused=true --output.repo_id=local/labelled_rgbd --output.root="$OUT/labelled_rgbd" --overwrite=true \
    --report_dir="$OUT/labels_report" --progress=false
fi
if [ ! -f "$OUT/true/meta/info.json" ]; then
  echo "== record the same $EPISODES demos as the training recording (the env's default clouds)"
  $BIN/lerobot-ximitator-record --env="$ENV" --task="$TASK" --num_episodes="$EPISODES" --seed=0 \
    --dataset.repo_id=local/true --dataset.root="$OUT/true" --overwrite=true --progress=false
fi
if [ ! -f "$OUT/labelled/meta/info.json" ]; then
  echo "== the labelled copy of the training recording"
  $BIN/python - "$OUT" <<'PY'
import json, shutil, sys
from pathlib import Path

import numpy as np
from lerobot.datasets.dataset_tools import delete_episodes, remove_feature
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_ximitator.data.object_pose import add_object_pose
from lerobot_ximitator.features import OBJECT_POSE

out = Path(sys.argv[1])
def poses(name):
    ds = LeRobotDataset(f"local/{name}", root=out / name)
    return ds, np.asarray(ds.hf_dataset.with_format("numpy")[OBJECT_POSE], dtype=np.float64)
train, true = poses("true")
_, true_rgbd = poses("rgbd")
_, labels = poses("labelled_rgbd")
if true.shape != true_rgbd.shape or not np.allclose(true, true_rgbd, atol=1e-6):
    sys.exit(f"the training recording's true poses are not the RGB-D recording's ({true.shape} vs {true_rgbd.shape},"
             f" max difference {np.abs(true - true_rgbd).max() if true.shape == true_rgbd.shape else 'n/a'}): "
             "the two recordings are not the same demos")
print(f"same demos: {len(true)} frames, true poses equal to {np.abs(true - true_rgbd).max():.1e}")
dropped = json.loads((out / "labels_report" / "report.json").read_text())["dropped_episodes"]
shutil.rmtree(out / "true_kept", ignore_errors=True)
kept = delete_episodes(train, dropped, output_dir=out / "true_kept", repo_id="local/true_kept") if dropped else None
if kept is None:
    shutil.copytree(out / "true", out / "true_kept")
    kept = LeRobotDataset("local/true_kept", root=out / "true_kept")
print(f"both arms: {kept.meta.total_episodes} episodes, {kept.meta.total_frames} frames (dropped: {dropped})")
if kept.meta.total_frames != len(labels):
    sys.exit(f"{kept.meta.total_frames} frames kept but {len(labels)} labels")
stripped = out / "labelled.stripped"
shutil.rmtree(stripped, ignore_errors=True)
try:
    source = remove_feature(kept, OBJECT_POSE, output_dir=stripped, repo_id="local/labelled")
    add_object_pose(source, labels, output_dir=out / "labelled", repo_id="local/labelled")
finally:
    shutil.rmtree(stripped, ignore_errors=True)
PY
fi
for kind in true_kept labelled; do
  if [ ! -f "$OUT/train_$kind/checkpoints/last/pretrained_model/config.json" ]; then
    echo "== train x_dp3 on the $kind poses ($STEPS steps, batch $BATCH)"
    rm -rf "$OUT/train_$kind"
    $BIN/lerobot-train --policy.type=x_dp3 --dataset.repo_id="local/$kind" --dataset.root="$OUT/$kind" \
      --output_dir="$OUT/train_$kind" --steps="$STEPS" --batch_size="$BATCH" --save_freq="$STEPS" --log_freq=100 \
      --num_workers=0 --seed=1000 --policy.scheduler_warmup_steps="$WARMUP" --policy.device=cpu \
      --policy.push_to_hub=false --wandb.enable=false
  fi
  if [ ! -f "$OUT/eval_$kind/eval_info.json" ]; then
    echo "== evaluate the $kind-pose policy ($EVAL_EPISODES episodes)"
    rm -rf "$OUT/eval_$kind"
    $BIN/lerobot-eval --policy.path="$OUT/train_$kind/checkpoints/last/pretrained_model" --policy.device=cpu \
      --env.type="$ENV_TYPE" --env.task="$TASK" --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size="$EVAL_BATCH" \
      --seed=1000 --output_dir="$OUT/eval_$kind"
  fi
done
$BIN/python - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
report = json.loads((out / "labels_report" / "report.json").read_text())
res = {}
for kind, arm in (("true_kept", "true"), ("labelled", "labelled")):
    info = json.loads((out / f"eval_{kind}" / "eval_info.json").read_text())
    res[f"success_{arm}_poses"] = info["overall"]["pc_success"]
    res[f"successes_{arm}_poses"] = [int(s) for s in info["per_task"][0]["metrics"]["successes"]]
res["dropped_episodes"] = report.get("dropped_episodes")
res["label_errors_all_frames"] = report.get("errors_vs_existing")
res["label_errors_measured_frames"] = report.get("errors_vs_existing_measured")
(out / "results.json").write_text(json.dumps(res, indent=1))
print(json.dumps(res, indent=1))
PY
