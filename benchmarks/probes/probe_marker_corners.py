"""Marker labels' error against the drawn pose: how the sticker is drawn x how ArUco refines its corners.

Scenes without a simulator (the test camera of tests/test_labels.py looking down at a plane, a marker at
a random tilt up to 50 degrees and a random in-plane turn), each marker labelled with its depth plane as
`lerobot-ximitator-label-poses --method=marker` does. Errors are split into the marker's in-plane angle
(about its normal) and the whole rotation; the last columns are the pose from the corners alone (no depth). Behind docs/labels.md's choice of `CORNER_REFINE_CONTOUR`
and the sticker's supersampling.

    .venv/bin/python benchmarks/probes/probe_marker_corners.py > benchmarks/probes/marker_corners.txt
"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tests"))
import test_labels as scene  # noqa: E402  (the tests' camera, plane depth and marker file)

from lerobot_ximitator.labels.markers import MarkerEstimator  # noqa: E402
from lerobot_ximitator.observation.sticker import draw_sticker, marker_image, sticker_side_m  # noqa: E402
from lerobot_ximitator.pose import transform_errors_np  # noqa: E402

SCENES = 60


def scenes(size_m: float, supersample: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(SCENES):
        rotvec = np.deg2rad([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(0, 360)])
        obj = scene.transform(rotvec, (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), 0.02))
        marker = obj @ scene.MARKER_ON_OBJECT
        depth = scene.plane_depth(marker)
        depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
        grey = np.full((scene.K.height, scene.K.width, 3), 90, np.uint8)
        image, _ = draw_sticker(grey, depth, scene.K, scene.CAM_TO_BASE, marker, marker_image("DICT_4X4_50", 3),
                                sticker_side_m("DICT_4X4_50", size_m), supersample=supersample)  # fmt: skip
        out.append((obj, image, np.rint(depth * 1000).astype(np.uint16)))
    return out


def measure(cases, size_m: float, refinement: str) -> str:
    est = MarkerEstimator(
        scene.markers(size_m=size_m), scene.calibration(), corner_refinement=refinement.lower()
    )
    in_plane, total, mm, side, corners_mm, corners_deg = [], [], [], [], [], []
    on_object = scene.MARKER_ON_OBJECT[:3, :3]
    for obj, image, depth in cases:
        seen = est.estimate({"cam": image}, depths={"cam": depth})[0]
        if seen is None:
            continue
        d_rot = (obj[:3, :3] @ on_object).T @ (seen.pose[:3, :3] @ on_object)  # in the marker's frame
        rotvec = np.degrees(Rotation.from_matrix(d_rot).as_rotvec())
        in_plane.append(abs(rotvec[2]))
        total.append(np.linalg.norm(rotvec))
        mm.append(transform_errors_np(seen.pose, obj)[0] * 1000)
        side.append(seen.side_px)
        alone = est.estimate({"cam": image})[0]  # the corners alone, no depth plane
        if alone is not None:
            alone_m, alone_deg = transform_errors_np(alone.pose, obj)
            corners_mm.append(alone_m * 1000)
            corners_deg.append(alone_deg)
    return (f"{refinement:8s} found {len(total):2d}/{len(cases)}  side {np.median(side):4.1f} px  median "
            f"{np.median(mm):4.2f} mm {np.median(total):4.2f} deg (in-plane {np.median(in_plane):4.2f})  "
            f"p90 {np.percentile(mm, 90):4.2f} mm {np.percentile(total, 90):4.2f} deg;  corners alone: median "
            f"{np.median(corners_mm):5.2f} mm {np.median(corners_deg):4.2f} deg")  # fmt: skip


def main() -> None:
    print(
        f"# {Path(__file__).name}: {SCENES} scenes per row, 640x480, f 600 px, marker 0.8 m away; cv2 {cv2.__version__}"
    )
    for size_m in (0.016, 0.025, 0.05):
        for supersample in (1, 8):
            cases = scenes(size_m, supersample)
            for refinement in ("NONE", "SUBPIX", "CONTOUR", "APRILTAG", "AUTO"):
                print(f"marker {size_m * 1000:.0f} mm, sticker drawn with {supersample}x{supersample} samples per pixel: "
                      + measure(cases, size_m, refinement))  # fmt: skip


if __name__ == "__main__":
    main()
