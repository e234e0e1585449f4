"""The opt-in decoded-frame cache (``cache_decoded_frames``): LeRobot's video frames, served from memory.

A cached dataset must return what LeRobot's own reader returns for every item (same dtype, shape,
padding flags and frames, to within :data:`frame_cache.MAX_LEVEL_DIFFERENCE` uint8 levels; measured
here: identical), for windows of several frames, episode subsets of the shared mp4 files, both output
formats and image transforms; it must not be pickled into DataLoader workers, must respect its byte
budget and must leave every dataset whose config does not opt in alone.
"""

from __future__ import annotations

import logging
import os
import pickle
from pathlib import Path

import lerobot.datasets.dataset_reader as lerobot_dataset_reader
import lerobot.datasets.factory as lerobot_factory
import numpy as np
import pytest
import torch
from lerobot.configs.default import DatasetConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
from lerobot.datasets.dataset_reader import DatasetReader
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.datasets.video_utils import FrameTimestampError
from lerobot.policies.act.configuration_act import ACTConfig
from loaders import REPORT_KEYS, lerobot_train_batches

import lerobot_ximitator  # noqa: F401  (installs the adapter)
from lerobot_ximitator.data import frame_cache, windows
from lerobot_ximitator.data.frame_cache import FrameCachedDatasetReader
from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config
from lerobot_ximitator.policies.x_dp3.configuration_x_dp3 import XDP3Config

FPS = 10
FRONT, SIDE = "observation.images.front", "observation.images.side"
CAMERAS = {FRONT: (64, 64), SIDE: (48, 64)}  # (height, width); non-square catches a transposed shape
EPISODE_LENGTHS = (20, 24, 28)  # unequal: a wrong episode offset in the shared mp4 cannot go unnoticed
# windows of several frames into the past and the future (clamped and padded at the episode ends)
VIDEO_WINDOWS = {
    FRONT: [i / FPS for i in range(-3, 3)],
    SIDE: [-1 / FPS, 0.0],
    "action": [i / FPS for i in range(5)],
    "observation.state": [-1 / FPS, 0.0],
}


def make_video_dataset(root: Path, episode_lengths=EPISODE_LENGTHS, cameras=CAMERAS) -> LeRobotDataset:
    """Synthetic frames: a gradient that shifts ~17 levels per frame plus a square that moves with t,
    so that consecutive frames differ by far more than the cache's tolerance everywhere."""
    features = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": ["a", "b", "c", "d"]},
        "action": {"dtype": "float32", "shape": (4,), "names": ["a", "b", "c", "d"]},
    }
    for key, (h, w) in cameras.items():
        features[key] = {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
    ds = LeRobotDataset.create(repo_id="local/video", fps=FPS, features=features, root=root, use_videos=True)
    for episode, length in enumerate(episode_lengths):
        for t in range(length):
            frame = {
                "observation.state": np.full(4, t, np.float32),
                "action": np.full(4, 100 * episode + t, np.float32),
                "task": "look",
            }
            for c, (key, (h, w)) in enumerate(cameras.items()):
                yy, xx = np.mgrid[0:h, 0:w]
                base = (2 * xx + yy + 17 * t + 60 * c + 40 * episode) % 256
                img = np.stack([base, (3 * base) % 256, 255 - base], -1).astype(np.uint8)
                img[(5 * t) % (h - 8) :][:8, :8] = 255
                frame[key] = img
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return ds


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    return make_video_dataset(tmp_path_factory.mktemp("frame_cache") / "video")


def build(ds: LeRobotDataset, *, cached: bool, **kwargs) -> LeRobotDataset:
    kwargs.setdefault("delta_timestamps", VIDEO_WINDOWS)
    out = LeRobotDataset(ds.repo_id, root=ds.root, **kwargs)
    assert type(out.reader) is DatasetReader
    if cached:
        windows.accelerate(out, columns=False, frames=True)
        assert type(out.reader) is FrameCachedDatasetReader
    return out


def assert_same_item(a: dict, b: dict, where) -> None:
    """Same keys, dtypes and shapes; exact values except video frames, within the cache's tolerance."""
    assert a.keys() == b.keys(), where
    for key, value in b.items():
        if not isinstance(value, torch.Tensor):
            assert value == a[key], (where, key)
            continue
        assert value.dtype == a[key].dtype and value.shape == a[key].shape, (where, key)
        if key in CAMERAS:
            difference = frame_cache.max_level_difference(a[key], value)
            assert difference <= frame_cache.MAX_LEVEL_DIFFERENCE, (where, key, difference)
        else:
            assert torch.equal(value, a[key]), (where, key)


class CountingDecoder:
    """Stands in for LeRobot's ``decode_video_frames`` and counts the calls."""

    def __init__(self):
        self.calls = 0
        self.original = lerobot_dataset_reader.decode_video_frames

    def __call__(self, *args, **kwargs):
        self.calls += 1
        return self.original(*args, **kwargs)


def train_config(ds: LeRobotDataset, policy, **dataset_kwargs) -> TrainPipelineConfig:
    return TrainPipelineConfig(
        dataset=DatasetConfig(repo_id=ds.repo_id, root=str(ds.root), **dataset_kwargs), policy=policy
    )


def act(cache: bool | None = None) -> ACTConfig:
    cfg = ACTConfig(device="cpu", chunk_size=5, n_action_steps=5)
    if cache is not None:
        cfg.cache_decoded_frames = cache  # LeRobot's config has no such field: an explicit opt-in
    return cfg


def dp3(cache: bool) -> DP3Config:
    cfg = DP3Config(device="cpu")
    cfg.cache_decoded_frames = cache  # what x_act declares as a field
    return cfg


# --------------------------------------------------------------------------------------------
# Scoping: only configs that opt in
# --------------------------------------------------------------------------------------------


def test_compatibility_check_covers_the_frame_cache():
    windows.check_lerobot_compatibility()
    assert issubclass(windows.CachedDatasetReader, windows.ColumnCachedDatasetReader)
    assert issubclass(windows.CachedDatasetReader, FrameCachedDatasetReader)


@pytest.mark.parametrize(
    ("name", "cfg", "expected"),
    [
        ("act", act(), DatasetReader),
        ("act, cache_decoded_frames=False", act(False), DatasetReader),
        ("act, cache_decoded_frames=True", act(True), FrameCachedDatasetReader),
        ("x_dp3 (no attribute)", XDP3Config(device="cpu"), windows.ColumnCachedDatasetReader),
        ("dp3, cache_decoded_frames=False", dp3(False), windows.ColumnCachedDatasetReader),
        ("dp3, cache_decoded_frames=True", dp3(True), windows.CachedDatasetReader),
    ],
)
def test_only_configs_that_opt_in_get_the_frame_cache(video, name, cfg, expected):
    assert windows.wants_frame_cache(cfg) is (
        expected in (FrameCachedDatasetReader, windows.CachedDatasetReader)
    )
    dt = lerobot_factory.resolve_delta_timestamps(cfg, video.meta)
    marked = isinstance(dt, windows.FastReadWindows)
    assert marked is (expected is not DatasetReader), name
    if marked:
        assert dt.column_reads is windows.wants_fast_reads(cfg)
        assert dt.decoded_frames is windows.wants_frame_cache(cfg)
        assert pickle.loads(pickle.dumps(dt)).decoded_frames is dt.decoded_frames  # the mark travels
    ds = lerobot_factory.make_dataset(train_config(video, cfg))
    assert type(ds) is LeRobotDataset and type(ds.reader) is expected, name
    train, held_out = lerobot_factory.make_train_eval_datasets(train_config(video, cfg, eval_split=0.34))
    assert type(train.reader) is type(held_out.reader) is expected, name


def test_without_the_opt_in_items_are_lerobots(video):
    ds = lerobot_factory.make_dataset(train_config(video, act()))
    reference = LeRobotDataset(
        video.repo_id, root=video.root, delta_timestamps=ds.delta_timestamps, return_uint8=True
    )
    assert type(ds.reader) is type(reference.reader) is DatasetReader
    assert "_frame_cache" not in ds.reader.__dict__
    for i in (0, 30, len(ds) - 1):
        item, expected = ds[i], reference[i]
        assert item.keys() == expected.keys()
        for key in CAMERAS:
            assert torch.equal(item[key], expected[key])


def test_the_off_switch_and_a_dataset_without_videos_keep_lerobots_reader(video, tmp_path, monkeypatch):
    from tiny_dataset import make_tiny_dataset

    tiny = make_tiny_dataset(tmp_path / "no_video", num_episodes=1, episode_length=8)
    assert type(lerobot_factory.make_dataset(train_config(tiny, act(True))).reader) is DatasetReader
    assert type(lerobot_factory.make_dataset(train_config(tiny, dp3(True))).reader) is (
        windows.ColumnCachedDatasetReader
    )
    monkeypatch.setenv(windows.FAST_READS_ENV, "0")
    assert type(lerobot_factory.make_dataset(train_config(video, act(True))).reader) is DatasetReader


# --------------------------------------------------------------------------------------------
# Identity of the items
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("return_uint8", [True, False])
@pytest.mark.parametrize("episodes", [None, [1], [2, 0]])
def test_every_item_equals_lerobots_and_comes_from_memory(
    video, monkeypatch, return_uint8, episodes, two_torch_threads
):
    cached = build(video, cached=True, return_uint8=return_uint8, episodes=episodes)
    reference = build(video, cached=False, return_uint8=return_uint8, episodes=episodes)
    threads = torch.get_num_threads()
    cached.reader.build_frame_cache()
    assert torch.get_num_threads() == threads  # the build runs on one intra-op thread, then restores
    assert set(cached.reader.cached_video_keys) == set(CAMERAS)
    in_use = episodes if episodes is not None else range(len(EPISODE_LENGTHS))
    frames = sum(EPISODE_LENGTHS[e] for e in in_use)
    assert cached.reader.frame_cache_bytes == frames * sum(h * w * 3 for h, w in CAMERAS.values())

    counter = CountingDecoder()
    monkeypatch.setattr(lerobot_dataset_reader, "decode_video_frames", counter)
    items = [cached[i] for i in range(len(cached))]
    assert counter.calls == 0, "a built cache must serve every frame without LeRobot's decoder"
    for i, item in enumerate(items):
        assert_same_item(item, reference[i], i)
    assert items[0][FRONT].shape == (6, 3, 64, 64) and items[0][SIDE].shape == (2, 3, 48, 64)
    assert items[0][FRONT].dtype == (torch.uint8 if return_uint8 else torch.float32)
    assert items[0][f"{FRONT}_is_pad"][:3].all() and not items[0][f"{FRONT}_is_pad"][3:].any()


@pytest.mark.parametrize("return_uint8", [True, False])
def test_the_pyav_backend_too(video, return_uint8):
    """The cache decodes with, and converts like, the reader's own backend."""
    kwargs = {"video_backend": "pyav", "return_uint8": return_uint8, "episodes": [0, 2]}
    cached, reference = build(video, cached=True, **kwargs), build(video, cached=False, **kwargs)
    for i in range(0, len(cached), 3):
        assert_same_item(cached[i], reference[i], i)
    assert set(cached.reader.cached_video_keys) == set(CAMERAS)


def test_single_frame_queries_are_squeezed_like_lerobots(video):
    """No window for the cameras (LeRobot queries [current timestamp]): (C, H, W) frames."""
    dt = {"action": [i / FPS for i in range(5)]}
    cached = build(video, cached=True, delta_timestamps=dt)
    reference = build(video, cached=False, delta_timestamps=dt)
    for i in range(len(cached)):
        assert_same_item(cached[i], reference[i], i)
    assert cached[5][FRONT].shape == (3, 64, 64)
    assert set(cached.reader.cached_video_keys) == set(CAMERAS)


def test_the_lerobot_train_path_with_both_caches(video):
    """make_dataset (return_uint8=True, ACT-style windows) for a config with both caches."""
    cached = lerobot_factory.make_dataset(train_config(video, dp3(True), episodes=[2, 1]))
    assert type(cached.reader) is windows.CachedDatasetReader
    reference = LeRobotDataset(
        video.repo_id,
        root=video.root,
        episodes=[2, 1],
        delta_timestamps=cached.delta_timestamps,
        return_uint8=True,
    )
    for i in range(len(cached)):
        assert_same_item(cached[i], reference[i], i)
    assert set(cached.reader.cached_video_keys) == set(CAMERAS)
    assert {"action", "observation.state"} <= set(cached.reader.cached_columns)


@pytest.mark.parametrize("return_uint8", [True, False])
@pytest.mark.parametrize("camera_windows", [True, False])
def test_image_transforms_still_apply_and_cannot_corrupt_the_cache(video, return_uint8, camera_windows):
    def brighten_in_place(frames: torch.Tensor) -> torch.Tensor:
        return frames.add_(64) if frames.dtype == torch.uint8 else frames.add_(0.25).clamp_(0, 1)

    kwargs = {"return_uint8": return_uint8}
    if not camera_windows:  # one (C, H, W) frame per camera, as for ACT
        kwargs["delta_timestamps"] = {"action": [i / FPS for i in range(5)]}
    cached = build(video, cached=True, image_transforms=brighten_in_place, **kwargs)
    reference = build(video, cached=False, image_transforms=brighten_in_place, **kwargs)
    plain = build(video, cached=False, **kwargs)
    for _ in range(2):  # the second pass would see brightened frames if the cache were written into
        for i in (0, 21, len(cached) - 1):
            assert_same_item(cached[i], reference[i], i)
            assert not torch.equal(cached[i][FRONT], plain[i][FRONT])


def _outcome(reader: DatasetReader, query: dict, ep_idx: int):
    try:
        return reader._query_videos(query, ep_idx)
    except Exception as error:
        return type(error)


@pytest.mark.parametrize(
    ("ep_idx", "timestamp"),
    [
        (0, 0.05),  # half-way between two frames: LeRobot raises FrameTimestampError
        (1, 0.3 + 5e-5),  # inside tolerance_s: LeRobot's nearest frame, the cached one
        (1, EPISODE_LENGTHS[1] / FPS),  # the next episode's first frame in the shared mp4 file
        (2, EPISODE_LENGTHS[2] / FPS),  # past the end of the file: LeRobot's decoder raises
        (0, -1 / FPS),
    ],
)
def test_a_timestamp_outside_the_episode_grid_behaves_as_on_lerobots_decoder(video, ep_idx, timestamp):
    cached = build(video, cached=True)
    cached.reader.build_frame_cache()
    query = {FRONT: [timestamp], SIDE: [0.0]}
    got, expected = (
        _outcome(cached.reader, query, ep_idx),
        _outcome(build(video, cached=False).reader, query, ep_idx),
    )
    if isinstance(expected, type):
        assert got is expected
    else:
        assert_same_item(got, expected, (ep_idx, timestamp))
    if timestamp == 0.05:
        assert expected is FrameTimestampError


# --------------------------------------------------------------------------------------------
# The check against LeRobot's decode
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "kept"), [("none", True), ("one level", True), ("two levels", False), ("next frame", False)]
)
def test_frames_that_differ_from_lerobots_decode_stay_on_lerobots_path(
    video, monkeypatch, caplog, change, kept
):
    original = FrameCachedDatasetReader._decode_episode

    def altered(self, key, ep_idx, frame_bytes):
        frames = original(self, key, ep_idx, frame_bytes)
        if change == "one level":
            return (frames.to(torch.int16) + 1).clamp(0, 255).to(torch.uint8)
        if change == "two levels":
            return (frames.to(torch.int16) + 2).clamp(0, 255).to(torch.uint8)
        if change == "next frame":  # an off-by-one frame index
            return torch.cat([frames[1:], frames[-1:]])
        return frames

    monkeypatch.setattr(FrameCachedDatasetReader, "_decode_episode", altered)
    cached = build(video, cached=True)
    reference = build(video, cached=False)
    with caplog.at_level(logging.WARNING, logger=frame_cache.__name__):
        cached.reader.build_frame_cache()
    assert (set(cached.reader.cached_video_keys) == set(CAMERAS)) is kept
    assert ("differs from LeRobot's decode" in caplog.text) is not kept
    if not kept:
        assert cached.reader.frame_cache_bytes == 0
        for i in (0, 25, len(cached) - 1):
            assert_same_item(cached[i], reference[i], i)  # exactly LeRobot's frames, from its decoder


def test_a_decoder_failure_while_building_stays_on_lerobots_path(video, monkeypatch, caplog):
    def failing(self, key, ep_idx, frame_bytes):
        raise RuntimeError("broken decoder")

    monkeypatch.setattr(FrameCachedDatasetReader, "_decode_episode", failing)
    cached = build(video, cached=True)
    with caplog.at_level(logging.WARNING, logger=frame_cache.__name__):
        item = cached[3]
    assert cached.reader.cached_video_keys == () and "broken decoder" in caplog.text
    assert_same_item(item, build(video, cached=False)[3], 3)


# --------------------------------------------------------------------------------------------
# Budget, pickling, DataLoader workers
# --------------------------------------------------------------------------------------------


def test_a_key_over_the_budget_stays_on_lerobots_decoder(video, monkeypatch, caplog):
    front_bytes = sum(EPISODE_LENGTHS) * 64 * 64 * 3
    side_bytes = sum(EPISODE_LENGTHS) * 48 * 64 * 3
    reference = build(video, cached=False)

    def cached_under(budget: int) -> set[str]:
        monkeypatch.setenv(frame_cache.FRAME_CACHE_MAX_BYTES_ENV, str(budget))
        assert frame_cache.max_cached_frame_bytes() == budget
        cached = build(video, cached=True)
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger=frame_cache.__name__):
            for i in (0, 30, len(cached) - 1):
                assert_same_item(cached[i], reference[i], (budget, i))
        assert cached.reader.frame_cache_bytes <= budget
        return set(cached.reader.cached_video_keys)

    assert cached_under(front_bytes + side_bytes) == {FRONT, SIDE}
    assert cached_under(front_bytes + side_bytes - 1) == {FRONT}  # FRONT is read first
    assert (
        "'observation.images.side' needs" in caplog.text
        and frame_cache.FRAME_CACHE_MAX_BYTES_ENV in caplog.text
    )
    assert cached_under(side_bytes) == {SIDE}
    assert cached_under(0) == set()
    monkeypatch.delenv(frame_cache.FRAME_CACHE_MAX_BYTES_ENV)
    assert frame_cache.max_cached_frame_bytes() == frame_cache.MAX_CACHED_FRAME_BYTES == 2 * 1024**3


def test_replacing_the_metadata_or_the_root_rebuilds_the_cache(video):
    cached = build(video, cached=True, episodes=[1])
    reference = build(video, cached=False, episodes=[1])
    cached[0]
    assert set(cached.reader.cached_video_keys) == set(CAMERAS)
    cached.reader._meta = LeRobotDatasetMetadata(video.repo_id, root=video.root)
    assert cached.reader.cached_video_keys == ()
    assert_same_item(cached[5], reference[5], 5)
    assert set(cached.reader.cached_video_keys) == set(CAMERAS)
    cached.reader.root = Path(str(video.root))  # an equal path: the cache stays
    assert set(cached.reader.cached_video_keys) == set(CAMERAS)
    cached.reader.root = video.root / "videos" / ".."  # the same directory, another root string
    assert cached.reader.cached_video_keys == ()
    assert_same_item(cached[7], reference[7], 7)
    assert set(cached.reader.cached_video_keys) == set(CAMERAS)


def test_the_cache_is_not_pickled(video):
    cached = lerobot_factory.make_dataset(train_config(video, dp3(True)))
    cached[0]
    assert cached.reader.frame_cache_bytes > 0 and cached.reader.cached_columns
    payload = pickle.dumps(cached)
    assert len(payload) < cached.reader.frame_cache_bytes / 10
    copy = pickle.loads(payload)
    assert type(copy.reader) is windows.CachedDatasetReader
    assert "_frame_cache" not in copy.reader.__dict__ and "_column_cache" not in copy.reader.__dict__
    assert "_frame_cache" in cached.reader.__dict__  # pickling does not drop the original's cache
    assert_same_item(copy[40], cached[40], 40)
    assert set(copy.reader.cached_video_keys) == set(CAMERAS)  # rebuilt in the new "process"


def test_dataloader_spawn_workers_build_their_own_cache_and_give_identical_batches(video):
    cached = lerobot_factory.make_dataset(train_config(video, act(True)))
    cached_batches = lerobot_train_batches(cached, batch_size=16, num_workers=2)
    assert "_frame_cache" not in cached.reader.__dict__  # the main process never read an item
    assert {b["_pid"] for b in cached_batches} - {os.getpid()}, "batches must come from worker processes"
    # the same sampler order, read in this process by LeRobot's own reader (after the workers are gone)
    reference = LeRobotDataset(
        video.repo_id, root=video.root, delta_timestamps=cached.delta_timestamps, return_uint8=True
    )
    reference_batches = lerobot_train_batches(reference, batch_size=16, num_workers=0)
    assert len(cached_batches) == len(reference_batches) == 5
    for n, (a, b) in enumerate(zip(cached_batches, reference_batches, strict=True)):
        assert a.pop("_reader") == "FrameCachedDatasetReader"
        assert set(a.pop("_videos")) == set(CAMERAS)
        for key in REPORT_KEYS:
            b.pop(key)
        a.pop("_pid"), a.pop("_cached")
        assert_same_item(a, b, n)
