#!/usr/bin/env bash
# Marker labels on the Fetch block with the RGB stored as LeRobot's AV1 video or as lossless images,
# each with and without the depth refinement (issue 24: the markers' 2.2 degree median on the blocks).
# Records 2 scripted pick-and-place demos per storage mode (same seeds), labels them by marker, and prints
# the report's errors against the simulator's poses. About 8 minutes on 2 cores.
#   bash benchmarks/labels_codec.sh > benchmarks/results/labels_codec.txt
# Knobs: OBJECT=shelf (MetaWorld shelf-place's block at 1280x960, as bench_labels.py) or OBJECT=door (MetaWorld
# door-open's door at 640x480) instead of Fetch's block; DEPTHS="true" to label with the depth refinement only;
# CORNERS="subpix contour auto" to compare ArUco's corner refinements (--marker_corners, default auto);
# EPISODES (default 2).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=egl HF_HUB_OFFLINE=1 OMP_NUM_THREADS=1
B=.venv/bin
OBJECT=${OBJECT:-fetch}
DEPTHS=${DEPTHS:-true false}
CORNERS=${CORNERS:-auto}
EPISODES=${EPISODES:-2}
case "$OBJECT" in
  fetch) REC=(--env=fetch --task=pick_and_place --obs.image_height=480 --obs.image_width=640) ;;
  shelf) REC=(--task=shelf-place-v3 "--obs.cameras=[corner2]" --obs.image_height=960 --obs.image_width=1280) ;;
  door) REC=(--task=door-open-v3 "--obs.cameras=[corner2]" --obs.image_height=480 --obs.image_width=640) ;;
  *) echo "OBJECT must be fetch, shelf or door" >&2; exit 2 ;;
esac
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
echo "# bash benchmarks/labels_codec.sh  (commit $(git rev-parse --short HEAD), $(date -u +%F))"
echo "# $OBJECT (${REC[*]}), $EPISODES demos, RGB-D, ArUco sticker; errors on the frames the labeller measured"
for mode in video image; do
  $B/lerobot-ximitator-record "${REC[@]}" --num_episodes="$EPISODES" --obs.depth=true --sticker.enabled=true --dataset.image_mode=$mode \
    --dataset.root="$TMP/rec_$mode" --dataset.repo_id=local/lp --progress=false > "$TMP/rec_$mode.log" 2>&1
  for depth in $DEPTHS; do
  for corners in $CORNERS; do
    out="$TMP/lab_${mode}_${depth}_$corners"
    $B/lerobot-ximitator-label-poses --repo_id=local/lp --root="$TMP/rec_$mode" --method=marker \
      --marker_depth=$depth --marker_corners=$corners --replace_existing=true --max_gap=1000 --output.root="$out" --output.repo_id=local/lpl \
      --report_dir="$out.report" --progress=false > "$out.log" 2>&1
    $B/python -c "
import json, sys
r = json.load(open(sys.argv[1]))['errors_vs_existing_measured']
print(f\"rgb={sys.argv[2]:<5} marker_depth={sys.argv[3]:<5} corners={sys.argv[4]:<7} frames {r['frames']:3d}  median {r['median_mm']:6.2f} mm {r['median_deg']:6.2f} deg\"
      f\"  p90 {r['p90_mm']:6.2f} mm {r['p90_deg']:6.2f} deg  max {r['max_mm']:6.2f} mm {r['max_deg']:6.2f} deg  over 1cm/5deg {r['over_1cm_or_5deg']}\")
" "$out.report/report.json" $mode $depth $corners
  done
  done
done
