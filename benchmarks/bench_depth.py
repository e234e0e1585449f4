"""Cost of the depth -> point cloud step at a real camera's size: 640x480 depth to 512 points, 1 and 2 cameras.

The frames are MuJoCo renders of MetaWorld door-open-v3 at 640x480 (corner2 and corner3, as uint16
millimetres, like a RealSense), with their calibrations read from the model, cropped to the default
preset's workspace box. Timed: ``DepthCloudMaker.make`` (unproject, range check, crop, FPS) per frame,
split into the part before sampling and the sampling, at pixel strides 1, 2 and 4; and the whole
preprocessor step on a ``torch.uint16`` (1, 1, H, W) batch as ``lerobot-rollout`` hands it over.
Goal (issue 22): at most 10 ms per camera, so a 30 Hz robot loop keeps its rate.

    MUJOCO_GL=egl .venv/bin/python benchmarks/bench_depth.py --out=benchmarks/results/depth_step.txt
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
import torch
from bench_common import command, interleaved, loadavg, machine

from lerobot_ximitator.depth_step import DepthToPointCloudStep, depth_key
from lerobot_ximitator.envs.metaworld_sim import ObservationBuilder, make_metaworld_env, reset_metaworld_env
from lerobot_ximitator.observation.config import ObservationConfig
from lerobot_ximitator.observation.depth import CloudSettings, DepthCloudMaker
from lerobot_ximitator.observation.sampling import sample_indices

H, W = 480, 640
CAMERAS = {"corner2": {}, "corner3": {"camera_pos": []}}


def frames() -> tuple[dict, dict]:
    env = make_metaworld_env("door-open-v3")
    reset_metaworld_env(env, 3)
    depths, calibs = {}, {}
    for name, extra in CAMERAS.items():
        b = ObservationBuilder(env, "door-open-v3", ObservationConfig(camera_name=name, depth=True,
                                                                       image_height=H, image_width=W, **extra))  # fmt: skip
        depths[name] = b.build()["depth"][..., 0]
        calibs[name] = b.camera_calibration()
        b.close()
    env.close()
    return depths, calibs


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    depths, calibs = frames()
    preset = ObservationConfig()
    lines = [
        "Depth -> point cloud at 640x480 (benchmarks/bench_depth.py)",
        f"command: {command()}",
        f"machine: {machine()}; load at start {loadavg()}",
        f"frames: MetaWorld door-open-v3 seed 3, cameras {list(CAMERAS)}, uint16 mm; crop: the default preset's box; "
        f"512 points; {args.repeats} repeats, interleaved, medians (min)",
        "",
        "| cameras | pixel stride | points before sampling | unproject + range + crop (ms) | FPS (ms) | total (ms) | per camera (ms) | goal <= 10 ms/camera |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for cams in (["corner2"], ["corner2", "corner3"]):
        for stride in (1, 2, 4):  # explicit; the default (None) is 2 at 480x640
            settings = CloudSettings(num_points=512, crop_min=preset.crop_min, crop_max=preset.crop_max,
                                     depth_min=0.1, depth_max=3.0, pixel_stride=stride)  # fmt: skip
            maker = DepthCloudMaker({c: calibs[c] for c in cams}, settings)
            imgs = {c: depths[c] for c in cams}

            def points(maker=maker, imgs=imgs):
                return np.concatenate([maker.camera_points(c, imgs[c]) for c in sorted(imgs)])

            n = points().shape[0]
            pts = points()
            t = interleaved(
                {"points": points, "fps": lambda pts=pts: sample_indices(pts, 512, 5),
                 "make": lambda maker=maker, imgs=imgs: maker.make(imgs)},
                repeats=args.repeats, warmup=2,
            )  # fmt: skip
            per = t["make"].median * 1e3 / len(cams)
            lines.append(
                f"| {len(cams)} | {stride} | {n} | {t['points'].median * 1e3:.1f} ({t['points'].min * 1e3:.1f}) | "
                f"{t['fps'].median * 1e3:.1f} ({t['fps'].min * 1e3:.1f}) | {t['make'].median * 1e3:.1f} "
                f"({t['make'].min * 1e3:.1f}) | {per:.1f} | {'PASS' if per <= 10 else 'MISS'} |"
            )
    calib = {"cameras": {"corner2": calibs["corner2"].to_dict()}}
    for stride in (1, 2):
        step = DepthToPointCloudStep(calibration=calib, settings=dataclasses.asdict(CloudSettings(
            num_points=512, crop_min=preset.crop_min, crop_max=preset.crop_max, depth_max=3.0, pixel_stride=stride)))  # fmt: skip
        obs = {
            depth_key("corner2"): torch.from_numpy(depths["corner2"].astype(np.int32)).to(torch.uint16)[
                None, None
            ]
        }
        ts = []
        for _ in range(args.repeats + 2):
            t0 = time.perf_counter()
            step.observation(dict(obs))
            ts.append(time.perf_counter() - t0)
        ts = ts[2:]
        lines.append("")
        lines.append(f"preprocessor step, 1 camera, torch.uint16 (1, 1, 480, 640) in, stride {stride}: "
                     f"median {np.median(ts) * 1e3:.1f} ms, min {min(ts) * 1e3:.1f} ms")  # fmt: skip
    lines.append(f"load at end {loadavg()}")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
