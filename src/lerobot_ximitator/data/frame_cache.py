"""An opt-in in-memory cache of decoded video frames for LeRobot 0.6.1's ``DatasetReader``.

LeRobot decodes the video frames of every sample it reads (``DatasetReader._query_videos`` calls
``decode_video_frames`` once per camera and sample: a seek to a keyframe, then decoding forward). On a
2-core CPU that is about half of the ~10 ms LeRobot takes per sample of two 128x128 cameras with ACT's
windows here, the other half being its read of the 100-step action window (which the fast column
reads remove). For a small dataset every frame fits in memory as uint8:
:class:`FrameCachedDatasetReader` decodes each (episode, camera) of the episodes in use once per
process and then serves ``_query_videos`` from memory.

* **What is cached.** For each RGB video key, on its first read, every frame of every episode in use
  (``reader.episodes``, or all), as one uint8 ``(T, C, H, W)`` tensor per episode, decoded by LeRobot's
  own ``decode_video_frames`` with the reader's backend and tolerance, at the episode's timestamps
  ``from_timestamp + j / fps`` (``videos/<key>/from_timestamp`` locates the episode in the mp4 file
  that LeRobot v3 datasets share between episodes; each episode's range of the file is decoded once,
  in chunks of at most :data:`DECODE_CHUNK_BYTES`, with torch limited to one intra-op thread for the
  duration of the build, see :func:`lerobot_ximitator.threads.one_intra_op_thread`). Depth videos stay on LeRobot's path.
* **Lookup.** A query timestamp ``ts`` (episode-relative, as LeRobot passes it) maps to frame
  ``j = round(ts * fps)`` of the episode. LeRobot would decode the frame nearest to
  ``from_timestamp + ts`` and raise if it is ``tolerance_s`` or more away; the cache serves ``j`` only
  when ``|ts - j / fps| < tolerance_s`` and ``0 <= j < T`` (so the nearest frame is the same one) and
  sends any other query to LeRobot's decoder, which returns or raises what it always does.
* **Output.** Exactly LeRobot's format: a copy of the frames (a transform that writes in place never
  touches the cache), uint8 when the reader's ``return_uint8`` is set (``lerobot-train``'s factories
  set it), else float32 in [0, 1] converted with the same expression as the backend's decoder, and
  ``squeeze(0)`` as LeRobot does. ``image_transforms`` and the depth-unit conversion run afterwards in
  LeRobot's ``get_item``, unchanged.
* **Check.** After decoding a key, sample frames (first, middle and last frame of the first, middle and
  last episode in use, and one 3-frame window) are compared with LeRobot's own ``_query_videos``, i.e.
  a per-sample seek and decode. Tolerance: at most :data:`MAX_LEVEL_DIFFERENCE` (1) uint8 level per
  pixel (1/255 in float output). The cache decodes an episode forward from its first keyframe, LeRobot
  from the keyframe before each sample; for the AV1 videos LeRobot writes, with either backend
  (torchcodec, pyav), the two are bit-identical (measured: max difference 0), and the one level allows
  for decoders or colour converters whose rounding depends on the decode path without masking a wrong
  frame (neighbouring frames of real video differ by many levels somewhere in the image). A key
  whose sample frames differ by more, or whose decode fails, stays on LeRobot's decoder with a warning.
* **Budget.** At most :data:`MAX_CACHED_FRAME_BYTES` (2 GiB; ``$LEROBOT_XIMITATOR_FRAME_CACHE_MAX_BYTES``)
  per reader and per process, counted as ``C * H * W`` bytes per frame before decoding; a key that does
  not fit in what is left stays on LeRobot's decoder with a warning. Each DataLoader worker builds its
  own cache (the cache is not pickled, :meth:`FrameCachedDatasetReader.__getstate__`), so
  ``num_workers=W`` may hold W times the budget.

Which datasets use this reader is decided in :mod:`lerobot_ximitator.data.windows` (the
``cache_decoded_frames`` config attribute); this module only implements it.
"""

from __future__ import annotations

import inspect
import logging
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any

import lerobot.datasets.dataset_reader as lerobot_dataset_reader
import numpy as np
import torch
from lerobot.datasets.dataset_reader import DatasetReader

from lerobot_ximitator.threads import one_intra_op_thread

logger = logging.getLogger(__name__)

FRAME_CACHE_MAX_BYTES_ENV = "LEROBOT_XIMITATOR_FRAME_CACHE_MAX_BYTES"
"""Environment variable: overrides :data:`MAX_CACHED_FRAME_BYTES` (an integer number of bytes)."""

MAX_CACHED_FRAME_BYTES = 2 * 1024**3
"""The most one reader's frame cache holds, all its video keys together (2 GiB), per process."""

MAX_LEVEL_DIFFERENCE = 1
"""Largest per-pixel difference, in uint8 levels, tolerated between cached frames and LeRobot's decode."""

DECODE_CHUNK_BYTES = 64 * 1024**2
"""Frames decoded per ``decode_video_frames`` call while building, in bytes (bounds the peak memory)."""

_UNPICKLED_STATE = ("_frame_cache", "_column_cache")
"""Per-process caches of this package's readers: never shipped to DataLoader workers."""


def max_cached_frame_bytes() -> int:
    """The frame budget of one reader: ``$LEROBOT_XIMITATOR_FRAME_CACHE_MAX_BYTES`` or the default."""
    value = os.environ.get(FRAME_CACHE_MAX_BYTES_ENV)
    return int(value) if value else MAX_CACHED_FRAME_BYTES


def state_without_caches(reader: Any) -> dict:
    """``reader.__dict__`` without the per-process caches (what ``__getstate__`` returns)."""
    state = reader.__dict__.copy()
    for name in _UNPICKLED_STATE:
        state.pop(name, None)
    return state


def to_lerobot_float(frames: torch.Tensor, backend: str | None) -> torch.Tensor:
    """uint8 frames -> float32 in [0, 1], with the expression LeRobot's decoder for ``backend`` uses."""
    if backend == "torchcodec":
        return (frames / 255.0).type(torch.float32)
    return frames.type(torch.float32) / 255


def max_level_difference(a: torch.Tensor, b: torch.Tensor) -> float:
    """Largest per-pixel difference in uint8 levels (inf when dtypes or shapes differ)."""
    if a.dtype != b.dtype or a.shape != b.shape:
        return math.inf
    if a.dtype == torch.uint8:
        return float((a.to(torch.int16) - b.to(torch.int16)).abs().max()) if a.numel() else 0.0
    # float32 k/255 values: round away the representation error of the division
    return round(float((a.double() - b.double()).abs().max()) * 255, 3) if a.numel() else 0.0


@dataclass
class _FrameCache:
    """Decoded frames for one (root, episode list, metadata) of a reader; void once any is replaced."""

    root: str
    episodes: Any
    """The reader's ``episodes`` object itself (identity: LeRobot never edits the list in place)."""
    meta: Any
    keys: dict[str, dict[int, torch.Tensor] | None] = field(default_factory=dict)
    """video key -> episode index -> uint8 (T, C, H, W), or None: LeRobot's decoder."""
    charged_bytes: int = 0
    build_seconds: dict[str, float] = field(default_factory=dict)

    def serves(self, reader: DatasetReader) -> bool:
        return (
            self.meta is reader._meta and self.episodes is reader.episodes and self.root == str(reader.root)
        )


class FrameCachedDatasetReader(DatasetReader):
    """A ``DatasetReader`` whose ``_query_videos`` serves decoded frames from memory.

    Never constructed directly: :func:`lerobot_ximitator.data.windows.accelerate` switches the class of
    a reader LeRobot built. The cache is built lazily, per video key, on the first read that needs it,
    and rebuilt if the reader's ``root``, ``episodes`` or metadata object is replaced.
    """

    # ---- cache state ------------------------------------------------------------------------

    def _current_frame_cache(self) -> _FrameCache:
        cache: _FrameCache | None = self.__dict__.get("_frame_cache")
        if cache is None or not cache.serves(self):
            # holding references (not ids) means a new object is never taken for a collected old one
            cache = _FrameCache(root=str(self.root), episodes=self.episodes, meta=self._meta)
            self.__dict__["_frame_cache"] = cache
        return cache

    @property
    def cached_video_keys(self) -> tuple[str, ...]:
        """Video keys served from memory (built so far)."""
        cache: _FrameCache | None = self.__dict__.get("_frame_cache")
        if cache is None or not cache.serves(self):
            return ()
        return tuple(key for key, frames in cache.keys.items() if frames is not None)

    @property
    def frame_cache_bytes(self) -> int:
        """Bytes the frame cache holds (0 before the first read)."""
        cache: _FrameCache | None = self.__dict__.get("_frame_cache")
        return 0 if cache is None else cache.charged_bytes

    def build_frame_cache(self) -> None:
        """Decode every RGB video key now instead of on the first read (e.g. to time it)."""
        cache = self._current_frame_cache()
        for key in self._meta.video_keys:
            if key not in cache.keys:
                cache.keys[key] = self._build_video_key(key, cache)

    # ---- building -----------------------------------------------------------------------------

    def _episodes_in_use(self) -> list[int]:
        return list(range(self._meta.total_episodes)) if self.episodes is None else list(self.episodes)

    def _episode_length(self, ep_idx: int) -> int:
        ep = self._meta.episodes[ep_idx]
        return int(ep["dataset_to_index"]) - int(ep["dataset_from_index"])

    def _decode_episode(self, key: str, ep_idx: int, frame_bytes: int) -> torch.Tensor:
        """All frames of one episode of ``key``, uint8 (T, C, H, W), decoded by LeRobot's decoder."""
        ep = self._meta.episodes[ep_idx]
        from_timestamp = ep[f"videos/{key}/from_timestamp"]
        video_path = self.root / self._meta.get_video_file_path(ep_idx, key)
        length, fps = self._episode_length(ep_idx), self._meta.fps
        chunk = max(1, DECODE_CHUNK_BYTES // frame_bytes)
        frames: torch.Tensor | None = None
        for start in range(0, length, chunk):
            stop = min(length, start + chunk)
            # looked up at call time: the name LeRobot's reader itself decodes with
            decoded = lerobot_dataset_reader.decode_video_frames(
                video_path,
                [from_timestamp + j / fps for j in range(start, stop)],
                self._tolerance_s,
                self._video_backend,
                return_uint8=True,
                is_depth=False,
            )
            if decoded.dtype != torch.uint8 or decoded.ndim != 4 or decoded.shape[0] != stop - start:
                raise ValueError(f"decoded {tuple(decoded.shape)} {decoded.dtype} for {stop - start} frames")
            if math.prod(decoded.shape[1:]) != frame_bytes:
                raise ValueError(
                    f"decoded frames of shape {tuple(decoded.shape[1:])}, not {frame_bytes} bytes"
                )
            if frames is None:
                frames = torch.empty((length, *decoded.shape[1:]), dtype=torch.uint8)
            frames[start:stop] = decoded
        if frames is None:
            raise ValueError("empty episode")
        return frames

    def _verification_queries(self, episodes: list[int]) -> list[tuple[int, list[float]]]:
        fps = self._meta.fps
        picked = sorted({episodes[0], episodes[len(episodes) // 2], episodes[-1]}, key=episodes.index)
        queries = []
        for ep_idx in picked:
            length = self._episode_length(ep_idx)
            queries += [(ep_idx, [j / fps]) for j in sorted({0, length // 2, length - 1})]
        first_length = self._episode_length(picked[0])
        queries.append((picked[0], [j / fps for j in sorted({0, first_length // 2, first_length - 1})]))
        return queries

    def _decode_and_check(
        self, key: str, episodes: list[int], frame_bytes: int
    ) -> tuple[dict[int, torch.Tensor], float] | None:
        """Decode every episode of ``key`` and compare sample frames with LeRobot's own decode.

        Returns the frames and the largest difference seen (uint8 levels), or None (with a warning)
        if decoding fails or the difference is over :data:`MAX_LEVEL_DIFFERENCE`.
        """
        try:
            frames = {ep: self._decode_episode(key, ep, frame_bytes) for ep in episodes}
        except Exception as error:  # any decoder failure: LeRobot's own path decides later
            logger.warning(
                "decoded-frame cache: decoding '%s' failed (%s: %s); it stays on LeRobot's video decoder",
                key,
                type(error).__name__,
                error,
            )
            return None
        worst = 0.0
        for ep_idx, query_ts in self._verification_queries(episodes):
            cached = self._lookup(frames[ep_idx], query_ts)
            try:
                reference = DatasetReader._query_videos(self, {key: query_ts}, ep_idx)[key]
            except Exception as error:
                logger.warning(
                    "decoded-frame cache: LeRobot's decoder failed on '%s' (%s); it stays on that decoder",
                    key,
                    error,
                )
                return None
            worst = max(worst, math.inf if cached is None else max_level_difference(cached, reference))
            if worst > MAX_LEVEL_DIFFERENCE:
                logger.warning(
                    "decoded-frame cache: '%s' differs from LeRobot's decode (episode %d, timestamps %s: "
                    "%s levels, more than %d); it stays on LeRobot's video decoder",
                    key,
                    ep_idx,
                    query_ts,
                    worst,
                    MAX_LEVEL_DIFFERENCE,
                )
                return None
        return frames, worst

    def _build_video_key(self, key: str, cache: _FrameCache) -> dict[int, torch.Tensor] | None:
        """Every frame of ``key`` for the episodes in use, or None if it must stay on LeRobot's decoder."""
        if key in self._meta.depth_keys:
            return None
        episodes = self._episodes_in_use()
        feature = self._meta.features.get(key) or {}
        shape = feature.get("shape")
        if not episodes or not shape:
            return None
        frame_bytes = math.prod(int(s) for s in shape)
        nbytes = frame_bytes * sum(self._episode_length(ep) for ep in episodes)
        budget = max_cached_frame_bytes()
        if cache.charged_bytes + nbytes > budget:
            logger.warning(
                "decoded-frame cache: '%s' needs %.1f MiB, over what is left of the %.1f MiB budget; it "
                "stays on LeRobot's video decoder (set %s to raise the budget)",
                key,
                nbytes / 2**20,
                (budget - cache.charged_bytes) / 2**20,
                FRAME_CACHE_MAX_BYTES_ENV,
            )
            return None
        started = time.perf_counter()
        # LeRobot's decoder stacks the frames one copy each: keep those copies off the thread pool.
        with one_intra_op_thread():
            checked = self._decode_and_check(key, episodes, frame_bytes)
        if checked is None:
            return None
        frames, worst = checked
        cache.charged_bytes += nbytes
        cache.build_seconds[key] = time.perf_counter() - started
        logger.info(
            "decoded-frame cache: '%s' holds %d frames of %d episodes (%.1f MiB) after %.2f s; "
            "largest difference from LeRobot's decode on sample frames: %s levels",
            key,
            nbytes // frame_bytes,
            len(episodes),
            nbytes / 2**20,
            cache.build_seconds[key],
            worst,
        )
        return frames

    # ---- serving ------------------------------------------------------------------------------

    def _lookup(self, frames: torch.Tensor, query_ts: list[float]) -> torch.Tensor | None:
        """What LeRobot's ``_query_videos`` returns for ``query_ts`` from one episode's frames, or None."""
        fps = self._meta.fps
        rows = []
        for ts in query_ts:
            j = round(ts * fps)
            if not 0 <= j < frames.shape[0] or abs(ts - j / fps) >= self._tolerance_s:
                return None
            rows.append(j)
        # A copy (nothing downstream can write into the cache), made by numpy: torch's index_select
        # or clone of a frame above 32768 bytes goes through the intra-op thread pool, ~130 us per
        # 128x128 frame on a busy 2-core machine (and its spinning threads slow what follows), against
        # ~8 us for np.take.
        out = torch.from_numpy(np.take(frames.numpy(), rows, axis=0))
        if not self._return_uint8:
            out = to_lerobot_float(out, self._video_backend)
        return out.squeeze(0)

    def _query_videos(self, query_timestamps: dict[str, list[float]], ep_idx: int) -> dict[str, torch.Tensor]:
        cache = self._current_frame_cache()
        served: dict[str, torch.Tensor] = {}
        slow: dict[str, list[float]] = {}
        for key, query_ts in query_timestamps.items():
            if key not in cache.keys:
                cache.keys[key] = self._build_video_key(key, cache)
            episodes = cache.keys[key]
            frames = None if episodes is None else episodes.get(ep_idx)
            out = None if frames is None else self._lookup(frames, query_ts)
            if out is None:
                slow[key] = query_ts
            else:
                served[key] = out
        if slow:
            served.update(super()._query_videos(slow, ep_idx))
        return {key: served[key] for key in query_timestamps}

    def __getstate__(self) -> dict:
        # DataLoader workers started with spawn/forkserver (lerobot-train's default) get a pickled copy
        # of the dataset; each worker decodes its own frames on its first reads instead.
        return state_without_caches(self)


def check_frame_cache_compatibility(fail: Any) -> None:
    """Call ``fail(message)`` if what the frame cache relies on in LeRobot no longer looks like 0.6.1's."""
    params = list(inspect.signature(DatasetReader._query_videos).parameters)
    if params != ["self", "query_timestamps", "ep_idx"]:
        fail(f"DatasetReader._query_videos changed signature to {params}")
    source = inspect.getsource(DatasetReader._query_videos)
    for needle in (
        'videos/{vid_key}/from_timestamp"]',
        "from_timestamp + ts",
        "decode_video_frames(",
        ".squeeze(0)",
    ):
        if needle not in source:
            fail(f"DatasetReader._query_videos no longer contains {needle!r}")
    get_item = inspect.getsource(DatasetReader.get_item)
    videos_at, transforms_at = get_item.find("self._query_videos("), get_item.find("self._image_transforms(")
    if videos_at < 0 or transforms_at < videos_at:
        fail(
            "DatasetReader.get_item no longer decodes videos through _query_videos before the image transforms"
        )
    decode_params = list(inspect.signature(lerobot_dataset_reader.decode_video_frames).parameters)
    if decode_params[:6] != [
        "video_path",
        "timestamps",
        "tolerance_s",
        "backend",
        "return_uint8",
        "is_depth",
    ]:
        fail(f"lerobot's decode_video_frames changed signature to {decode_params}")
    reader_source = inspect.getsource(DatasetReader)
    for attribute in ("self._return_uint8", "self._video_backend", "self._tolerance_s", "self.episodes"):
        if attribute not in reader_source:
            fail(f"DatasetReader no longer has {attribute}")
