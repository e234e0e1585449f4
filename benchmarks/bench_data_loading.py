"""Fast column reads vs LeRobot's own reader, for x_dp3 windows of 512-point clouds.

Builds an on-disk LeRobotDataset with ``tests/tiny_dataset.py`` (10 episodes x 100 frames,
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

    .venv/bin/python benchmarks/bench_data_loading.py            # writes benchmarks/results/data_loading.txt
    .venv/bin/python benchmarks/bench_data_loading.py --quick    # smoke run, prints only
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

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))  # tiny_dataset.make_tiny_dataset

import lerobot.datasets.factory as lerobot_factory  # noqa: E402
from bench_common import command, interleaved_times, loadavg, machine  # noqa: E402
from lerobot.configs.default import DatasetConfig  # noqa: E402
from lerobot.configs.train import TrainPipelineConfig  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402
from lerobot.datasets.sampler import EpisodeAwareSampler  # noqa: E402
from tiny_dataset import make_tiny_dataset  # noqa: E402

import lerobot_ximitator  # noqa: E402, F401  (installs the factory hooks)
from lerobot_ximitator.data import windows  # noqa: E402
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config  # noqa: E402

NUM_POINTS, EPISODES, EPISODE_LENGTH, BATCH, SEED = 512, 10, 100, 64, 0
DEFAULT_OUT = REPO / "benchmarks" / "results" / "data_loading.txt"


def assert_identical(a: dict, b: dict, where: int) -> None:
    if a.keys() != b.keys():
        raise AssertionError(f"sample {where}: keys differ")
    for key, value in b.items():
        if isinstance(value, torch.Tensor):
            if value.dtype != a[key].dtype or not torch.equal(value, a[key]):
                raise AssertionError(f"sample {where}: '{key}' differs between the readers")
        elif value != a[key]:
            raise AssertionError(f"sample {where}: '{key}' differs between the readers")


def loader(ds: LeRobotDataset) -> torch.utils.data.DataLoader:
    sampler = EpisodeAwareSampler(
        ds.meta.episodes["dataset_from_index"],
        ds.meta.episodes["dataset_to_index"],
        episode_indices_to_use=ds.episodes,
        shuffle=True,
        seed=SEED,
        absolute_to_relative_idx=ds.absolute_to_relative_idx,
    )
    return torch.utils.data.DataLoader(ds, batch_size=BATCH, sampler=sampler, num_workers=0)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="fewer samples and repeats; prints only")
    parser.add_argument("--out", type=Path, default=None, help=f"results file (default {DEFAULT_OUT})")
    args = parser.parse_args()
    if not windows.fast_reads_enabled():
        raise SystemExit(f"{windows.FAST_READS_ENV}=0: nothing to compare")
    num_samples, repeats, batches, batch_repeats = (16, 3, 1, 3) if args.quick else (64, 7, 2, 5)
    started, load_start = time.perf_counter(), loadavg()

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ds"
        make_tiny_dataset(root, num_episodes=EPISODES, episode_length=EPISODE_LENGTH, num_points=NUM_POINTS)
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

        per_batch = interleaved_times({"fast": batch_pass(fast), "lerobot": batch_pass(lerobot_ds)}, batch_repeats)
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
        "Fast column reads vs LeRobot's DatasetReader: x_dp3 windows, 512-point clouds (cpu, one process)",
        f"command: {command()}",
        f"date:    {datetime.datetime.now(datetime.UTC).isoformat(timespec='seconds')}",
        f"machine: {machine()}",
        f"data:    {EPISODES} episodes x {EPISODE_LENGTH} frames, point cloud ({NUM_POINTS}, 3), state (4,), "
        "object pose (9,), action (4,), float32, no video",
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
    text = "\n".join(lines)
    print(text)
    if not args.quick:
        out = args.out or DEFAULT_OUT
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
        print(f"\nwritten to {out}")


if __name__ == "__main__":
    main()
