"""Fast column reads and the decoded-frame cache vs LeRobot's own reader.

Two cases (``--case columns``, ``--case video``; default both), each a section of the results file.

**columns**: fast column reads for x_dp3 windows of 512-point clouds. Builds an on-disk LeRobotDataset with ``tests/tiny_dataset.py`` (10 episodes x 100 frames,
``use_videos=False``; point cloud (512, 3), state (4,), object pose (9,), action (4,), all float32)
and two views of it with the SAME x_dp3 windows (2 frames of point cloud and state, 23 of object pose
and action):

* ``fast``: ``lerobot.datasets.factory.make_dataset(TrainPipelineConfig(policy=XDP3Config()))``, the
  path lerobot-train takes, which gives it lerobot_ximitator's ``ColumnCachedDatasetReader``;
* ``lerobot``: ``LeRobotDataset(..., delta_timestamps=<the same>)`` built directly, i.e. LeRobot
  0.6.1's own ``DatasetReader``.

It reports, as medians over interleaved repeats (fast, lerobot, then lerobot, fast, ...) timed with
``time.perf_counter``:

1. seconds per sample: ``ds[i]`` over the same seeded random indices, after one warm-up pass (so the
   fast reader's cache is built);
2. seconds per batch of 64 from ``torch.utils.data.DataLoader(num_workers=0)`` with lerobot-train's
   ``EpisodeAwareSampler(shuffle=True, seed=0)``;
3. the one-off cost of building the fast reader's cache (first ``ds[0]`` on a fresh dataset) and the
   bytes it holds.

It also checks that both readers return identical items on every index it times.

**video**: the decoded-frame cache (``cache_decoded_frames``, ``lerobot_ximitator.data.frame_cache``)
for stock ACT windows (one frame per camera, a 100-step action chunk) over a generated video
dataset: 10 episodes x 100 frames at 30 fps, two 128x128 RGB cameras encoded by LeRobot's default
encoder (AV1, g=2, crf 30), SYNTHETIC frames (a blocky random texture that pans one pixel per frame,
fine fixed noise and a moving square), state (6,) and action (6,). Three views, all made by
``lerobot.datasets.factory.make_dataset`` (lerobot-train's path: ``return_uint8=True``, LeRobot's
default video backend):

* ``lerobot``: ``ACTConfig()``: LeRobot's ``DatasetReader``, a seek + decode per camera and sample;
* ``frames``: ``ACTConfig`` with ``cache_decoded_frames=True``: ``FrameCachedDatasetReader``;
* ``frames+cols``: also ``fast_column_reads=True`` (``CachedDatasetReader``): what an X- image policy
  (x_act) with ``--policy.cache_decoded_frames=true`` gets.

It reports seconds per batch of 32 (``EpisodeAwareSampler(shuffle=True)``, ``num_workers=0``) and per
sample (interleaved medians, after a warm-up pass that builds the caches), the cache build time
(``build_frame_cache()`` on a fresh dataset, median of 3) and the bytes it holds, and checks on every
timed index that the cached items equal LeRobot's (frames to within the cache's tolerance; it reports
the largest difference seen).

    .venv/bin/python benchmarks/bench_data_loading.py                # both cases, writes benchmarks/results/data_loading.txt
    .venv/bin/python benchmarks/bench_data_loading.py --case video   # one case: rewrites only its section
    .venv/bin/python benchmarks/bench_data_loading.py --quick        # smoke run, prints only
"""

from __future__ import annotations

import argparse
import datetime
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # tiny_dataset.make_tiny_dataset

import lerobot.datasets.factory as lerobot_factory  # noqa: E402
from bench_common import command, interleaved_times, loadavg, machine  # noqa: E402
from lerobot.configs.default import DatasetConfig  # noqa: E402
from lerobot.configs.train import TrainPipelineConfig  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.datasets.sampler import EpisodeAwareSampler  # noqa: E402
from lerobot.policies.act.configuration_act import ACTConfig  # noqa: E402
from tiny_dataset import LAYOUTS, make_tiny_dataset  # noqa: E402

import lerobot_ximitator  # noqa: E402, F401  (installs the factory hooks)
from lerobot_ximitator.data import frame_cache, windows  # noqa: E402
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config  # noqa: E402

NUM_POINTS, EPISODES, EPISODE_LENGTH, BATCH, SEED = 512, 10, 100, 64, 0
DEFAULT_OUT = REPO / "benchmarks" / "results" / "data_loading.txt"
COLUMNS_TITLE = "Fast column reads vs LeRobot's DatasetReader"
VIDEO_TITLE = "Decoded-frame cache vs LeRobot's video decoder"
SECTION_TITLES = {"columns": COLUMNS_TITLE, "video": VIDEO_TITLE}
VIDEO_EPISODES, VIDEO_EPISODE_LENGTH, VIDEO_FPS, VIDEO_SIZE, VIDEO_BATCH = 10, 100, 30, 128, 32
VIDEO_CAMERAS = ("observation.images.top", "observation.images.wrist")


def assert_identical(a: dict, b: dict, where: int) -> None:
    if a.keys() != b.keys():
        raise AssertionError(f"sample {where}: keys differ")
    for key, value in b.items():
        if isinstance(value, torch.Tensor):
            if value.dtype != a[key].dtype or not torch.equal(value, a[key]):
                raise AssertionError(f"sample {where}: '{key}' differs between the readers")
        elif value != a[key]:
            raise AssertionError(f"sample {where}: '{key}' differs between the readers")


def loader(ds: LeRobotDataset, batch_size: int = BATCH) -> torch.utils.data.DataLoader:
    sampler = EpisodeAwareSampler(
        ds.meta.episodes["dataset_from_index"],
        ds.meta.episodes["dataset_to_index"],
        episode_indices_to_use=ds.episodes,
        shuffle=True,
        seed=SEED,
        absolute_to_relative_idx=ds.absolute_to_relative_idx,
    )
    return torch.utils.data.DataLoader(ds, batch_size=batch_size, sampler=sampler, num_workers=0)


def run_columns(args: argparse.Namespace) -> str:
    """The columns case: the section that starts with COLUMNS_TITLE."""
    num_samples, repeats, batches, batch_repeats = (16, 3, 1, 3) if args.quick else (64, 7, 2, 5)
    started, load_start = time.perf_counter(), loadavg()

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        make_tiny_dataset(root, num_episodes=EPISODES, episode_length=EPISODE_LENGTH, num_points=NUM_POINTS,
                          layout=args.layout)  # fmt: skip
        cfg = TrainPipelineConfig(
            dataset=DatasetConfig(repo_id="local/tiny", root=str(root)), policy=XDP3Config(device="cpu")
        )

        def make_fast() -> LeRobotDataset:
            return lerobot_factory.make_dataset(cfg)

        fast = make_fast()
        lerobot_ds = LeRobotDataset("local/tiny", root=root, delta_timestamps=fast.delta_timestamps)
        readers = {"fast": type(fast.reader).__name__, "lerobot": type(lerobot_ds.reader).__name__}
        if readers != {"fast": "ColumnCachedDatasetReader", "lerobot": "DatasetReader"}:
            raise SystemExit(f"unexpected readers {readers}")

        # one-off cost of the cache: first read on fresh datasets (median of 3)
        builds = []
        for _ in range(3):
            fresh = make_fast()
            t0 = time.perf_counter()
            fresh[0]
            builds.append(time.perf_counter() - t0)
        cache_bytes = fresh.reader._column_cache.charged_bytes

        g = torch.Generator().manual_seed(SEED)
        indices = torch.randint(0, len(fast), (num_samples,), generator=g).tolist()
        for i in indices:  # warm-up, and the identity check on every timed index
            assert_identical(fast[i], lerobot_ds[i], i)

        def samples(ds: LeRobotDataset) -> Callable[[], None]:
            return lambda: [ds[i] for i in indices]

        per_sample = interleaved_times({"fast": samples(fast), "lerobot": samples(lerobot_ds)}, repeats)
        per_sample = {k: [t / num_samples for t in v] for k, v in per_sample.items()}

        def batch_pass(ds: LeRobotDataset) -> Callable[[], None]:
            def run() -> None:
                it = iter(loader(ds))
                for _ in range(batches):
                    next(it)

            return run

        per_batch = interleaved_times(
            {"fast": batch_pass(fast), "lerobot": batch_pass(lerobot_ds)}, batch_repeats
        )
        per_batch = {k: [t / batches for t in v] for k, v in per_batch.items()}
        windows_used = {k: len(v) for k, v in fast.delta_timestamps.items()}

    def row(name: str, times: dict[str, list[float]], scale: float, unit: str) -> str:
        med = {k: statistics.median(v) for k, v in times.items()}
        mins = {k: min(v) for k, v in times.items()}
        return (
            f"{name:<28}{med['lerobot'] * scale:>14.2f}{med['fast'] * scale:>12.2f}"
            f"{med['lerobot'] / med['fast']:>10.1f}x{mins['lerobot'] / mins['fast']:>14.1f}x   {unit}"
        )

    lines = [
        f"{COLUMNS_TITLE}: x_dp3 windows, 512-point clouds (cpu, one process)",
        f"command: {command()}",
        f"date:    {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
        f"machine: {machine()}",
        f"data:    {EPISODES} episodes x {EPISODE_LENGTH} frames, point cloud ({NUM_POINTS}, 3) stored "
        + (
            "flat, (P*3,)"
            if args.layout == "flat"
            else "as a (P, 3) array column (recordings before the flat layout)"
        )
        + ", state (4,), object pose (9,), action (4,), float32, no video",
        f"frames loaded per sample: {windows_used}",
        f"readers: fast = {readers['fast']} (make_dataset for x_dp3), lerobot = {readers['lerobot']} "
        "(LeRobotDataset built directly, same windows)",
        f"repeats: {num_samples} samples x {repeats}, {batches} batches of {BATCH} x {batch_repeats}; "
        "medians, interleaved; items checked identical on every timed index",
        "",
        f"{'metric':<28}{'lerobot':>14}{'fast':>12}{'speed-up':>11}{'of mins':>15}",
        row("per sample", per_sample, 1e3, "ms"),
        row(f"per batch of {BATCH}, 0 workers", per_batch, 1e3, "ms"),
        f"{'fast cache build (1st read)':<28}{'':>14}{statistics.median(builds) * 1e3:>12.1f}"
        f"{'':>26}   ms, once per process; holds {cache_bytes / 2**20:.1f} MiB",
        "",
        f"wall time {time.perf_counter() - started:.0f} s; load average at start {load_start}, at end {loadavg()} "
        "(a 2-core machine shared with other processes: trust the speed-up more than the absolute times)",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# video: the decoded-frame cache
# --------------------------------------------------------------------------------------------


def make_video_dataset(root: Path) -> LeRobotDataset:
    """The synthetic 2-camera video dataset of the video case (see the module docstring)."""
    rng = np.random.default_rng(SEED)
    size, length = VIDEO_SIZE, VIDEO_EPISODE_LENGTH
    features = {
        "observation.state": {"dtype": "float32", "shape": (6,), "names": [f"s{i}" for i in range(6)]},
        "action": {"dtype": "float32", "shape": (6,), "names": [f"a{i}" for i in range(6)]},
    }
    for key in VIDEO_CAMERAS:
        features[key] = {"dtype": "video", "shape": (size, size, 3), "names": ["height", "width", "channels"]}
    ds = LeRobotDataset.create(
        repo_id="local/video_bench", fps=VIDEO_FPS, features=features, root=root, use_videos=True
    )
    # per camera: a blocky texture wider than the image (it pans), plus fine noise that stays put
    textures = {
        key: np.kron(rng.integers(0, 256, (size // 8, (size + length) // 8 + 1, 3)), np.ones((8, 8, 1)))
        for key in VIDEO_CAMERAS
    }
    grain = {key: rng.integers(-12, 13, (size, size, 3)) for key in VIDEO_CAMERAS}
    for episode in range(VIDEO_EPISODES):
        for t in range(length):
            frame = {
                "observation.state": rng.normal(0, 1, 6).astype(np.float32),
                "action": rng.normal(0, 1, 6).astype(np.float32),
                "task": "synthetic",
            }
            for c, key in enumerate(VIDEO_CAMERAS):
                img = textures[key][:, t : t + size] + grain[key]
                y = (3 * t + 40 * c + 13 * episode) % (size - 16)
                img[y : y + 16, y : y + 16] = 255
                frame[key] = np.clip(img, 0, 255).astype(np.uint8)
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return ds


def max_frame_difference(a: dict, b: dict, where: int) -> float:
    """Assert items equal (cameras to within the frame cache's tolerance); the largest frame difference."""
    if a.keys() != b.keys():
        raise AssertionError(f"sample {where}: keys differ")
    worst = 0.0
    for key, value in b.items():
        if key in VIDEO_CAMERAS:
            difference = frame_cache.max_level_difference(a[key], value)
            if difference > frame_cache.MAX_LEVEL_DIFFERENCE:
                raise AssertionError(f"sample {where}: '{key}' differs by {difference} levels")
            worst = max(worst, difference)
        elif isinstance(value, torch.Tensor):
            if value.dtype != a[key].dtype or not torch.equal(value, a[key]):
                raise AssertionError(f"sample {where}: '{key}' differs between the readers")
        elif value != a[key]:
            raise AssertionError(f"sample {where}: '{key}' differs between the readers")
    return worst


def run_video(args: argparse.Namespace) -> str:
    """The video case: the section that starts with VIDEO_TITLE."""
    num_samples, repeats, batches, batch_repeats = (8, 3, 1, 3) if args.quick else (32, 5, 2, 5)
    started, load_start = time.perf_counter(), loadavg()
    opt_ins = {
        "lerobot": {},
        "frames": {"cache_decoded_frames": True},
        "frames+cols": {"cache_decoded_frames": True, "fast_column_reads": True},
    }
    expected_readers = {
        "lerobot": "DatasetReader",
        "frames": "FrameCachedDatasetReader",
        "frames+cols": "CachedDatasetReader",
    }

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "video"
        t0 = time.perf_counter()
        make_video_dataset(root)
        make_seconds = time.perf_counter() - t0
        video_bytes = sum(f.stat().st_size for f in root.rglob("*.mp4"))

        def make(name: str) -> LeRobotDataset:
            policy = ACTConfig(device="cpu")
            for attribute, value in opt_ins[name].items():
                setattr(policy, attribute, value)  # LeRobot's ACTConfig has no such fields: explicit opt-ins
            cfg = TrainPipelineConfig(
                dataset=DatasetConfig(repo_id="local/video_bench", root=str(root)), policy=policy
            )
            return lerobot_factory.make_dataset(cfg)

        views = {name: make(name) for name in opt_ins}
        readers = {name: type(ds.reader).__name__ for name, ds in views.items()}
        if readers != expected_readers:
            raise SystemExit(f"unexpected readers {readers}")
        backend = views["lerobot"]._video_backend

        builds = []
        for _ in range(3):
            fresh = make("frames")
            t0 = time.perf_counter()
            fresh.reader.build_frame_cache()
            builds.append(time.perf_counter() - t0)
        if set(fresh.reader.cached_video_keys) != set(VIDEO_CAMERAS):
            raise SystemExit(f"the frame cache holds only {fresh.reader.cached_video_keys}")
        cache_bytes = fresh.reader.frame_cache_bytes
        del fresh

        g = torch.Generator().manual_seed(SEED)
        indices = torch.randint(0, len(views["lerobot"]), (num_samples,), generator=g).tolist()
        worst = 0.0
        for i in indices:  # warm-up (builds the caches), and the identity check on every timed index
            reference = views["lerobot"][i]
            for name in ("frames", "frames+cols"):
                worst = max(worst, max_frame_difference(views[name][i], reference, i))

        def samples(ds: LeRobotDataset) -> Callable[[], None]:
            return lambda: [ds[i] for i in indices]

        per_sample = interleaved_times({name: samples(ds) for name, ds in views.items()}, repeats)
        per_sample = {k: [t / num_samples for t in v] for k, v in per_sample.items()}

        def batch_pass(ds: LeRobotDataset) -> Callable[[], None]:
            def run() -> None:
                it = iter(loader(ds, VIDEO_BATCH))
                for _ in range(batches):
                    next(it)

            return run

        per_batch = interleaved_times({name: batch_pass(ds) for name, ds in views.items()}, batch_repeats)
        per_batch = {k: [t / batches for t in v] for k, v in per_batch.items()}
        windows_used = {k: len(v) for k, v in views["frames"].delta_timestamps.items()}

    def row(name: str, times: dict[str, list[float]], scale: float, unit: str) -> str:
        med = {k: statistics.median(v) for k, v in times.items()}
        mins = {k: min(v) for k, v in times.items()}
        speed = "".join(
            f"{med['lerobot'] / med[k]:>9.1f}x ({mins['lerobot'] / mins[k]:.1f}x)"
            for k in ("frames", "frames+cols")
        )
        return (
            f"{name:<28}{med['lerobot'] * scale:>10.2f}{med['frames'] * scale:>10.2f}"
            f"{med['frames+cols'] * scale:>13.2f}{speed}   {unit}"
        )

    frames_total = VIDEO_EPISODES * VIDEO_EPISODE_LENGTH * len(VIDEO_CAMERAS)
    lines = [
        f"{VIDEO_TITLE}: ACT windows, 2 cameras {VIDEO_SIZE}x{VIDEO_SIZE} (cpu, one process)",
        f"command: {command()}",
        f"date:    {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
        f"machine: {machine()}",
        f"data:    SYNTHETIC frames (generated, {make_seconds:.0f} s): {VIDEO_EPISODES} episodes x "
        f"{VIDEO_EPISODE_LENGTH} frames at {VIDEO_FPS} fps, cameras {list(VIDEO_CAMERAS)} "
        f"{VIDEO_SIZE}x{VIDEO_SIZE} RGB, LeRobot's default encoder (AV1, g=2, crf 30; "
        f"{video_bytes / 2**20:.1f} MiB of mp4), state (6,), action (6,); video backend {backend}",
        f"frames loaded per sample: {windows_used} (one frame per camera)",
        f"readers (all from make_dataset, return_uint8=True): lerobot = {readers['lerobot']} (ACTConfig()), "
        f"frames = {readers['frames']} (+cache_decoded_frames), frames+cols = {readers['frames+cols']} "
        "(+fast_column_reads)",
        f"repeats: {num_samples} samples x {repeats}, {batches} batches of {VIDEO_BATCH} x {batch_repeats}; "
        f"medians, interleaved; items checked on every timed index (largest frame difference: {worst:g} "
        f"uint8 levels, tolerance {frame_cache.MAX_LEVEL_DIFFERENCE})",
        "",
        f"{'metric':<28}{'lerobot':>10}{'frames':>10}{'frames+cols':>13}{'speed-up frames (of mins)':>26}"
        f"{'frames+cols':>14}",
        row("per sample", per_sample, 1e3, "ms"),
        row(f"per batch of {VIDEO_BATCH}, 0 workers", per_batch, 1e3, "ms"),
        f"{'frame cache build':<28}{'':>10}{statistics.median(builds):>10.2f}{'':>13}   s, once per process "
        f"(all {frames_total} frames); holds {cache_bytes / 2**20:.1f} MiB "
        f"({cache_bytes // frames_total} bytes per frame = C*H*W)",
        "",
        f"wall time {time.perf_counter() - started:.0f} s; load average at start {load_start}, at end {loadavg()} "
        "(a 2-core machine shared with other processes: trust the speed-up more than the absolute times)",
    ]
    return "\n".join(lines)


def write_sections(out: Path, sections: dict[str, str]) -> None:
    """Replace the given sections of the results file, keep the others, in SECTION_TITLES order."""
    existing: dict[str, list[str]] = {}
    current: str | None = None
    if out.exists():
        for line in out.read_text().splitlines():
            starts = [case for case, title in SECTION_TITLES.items() if line.startswith(title)]
            if starts:
                current = starts[0]
                existing[current] = []
            if current is not None:
                existing[current].append(line)
    merged = {case: "\n".join(lines).strip() for case, lines in existing.items()}
    merged.update(sections)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n\n\n".join(merged[case] for case in SECTION_TITLES if case in merged) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="fewer samples and repeats; prints only")
    parser.add_argument("--out", type=Path, default=None, help=f"results file (default {DEFAULT_OUT})")
    parser.add_argument(
        "--case", choices=("all", *SECTION_TITLES), default="all", help="which case to run (default all)"
    )
    parser.add_argument(
        "--layout", choices=LAYOUTS, default="flat",
        help="columns case: how the cloud is stored (flat: what this package writes; legacy: (P, 3) array)",
    )  # fmt: skip
    args = parser.parse_args()
    if not windows.fast_reads_enabled():
        raise SystemExit(f"{windows.FAST_READS_ENV}=0: nothing to compare")
    runners = {"columns": run_columns, "video": run_video}
    sections = {}
    for case in SECTION_TITLES:
        if args.case in ("all", case):
            sections[case] = runners[case](args)
            print(sections[case] + "\n")
    if not args.quick:
        out = args.out or DEFAULT_OUT
        write_sections(out, sections)
        print(f"written to {out}")


if __name__ == "__main__":
    main()
