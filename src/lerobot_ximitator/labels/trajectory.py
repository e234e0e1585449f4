"""An episode's pose track with holes -> every frame's pose: short gaps filled, long ones refused.

Interpolation is on SE(3) as two parts: translation linearly, rotation by spherical linear interpolation
(``scipy``'s ``Slerp``) between the good frames on either side. A gap at the start or end of an episode
(no good frame on one side) takes the nearest good pose ("held"). A gap longer than ``max_gap`` frames
is an error that lists the frames: the labeller never invents a pose over a stretch it did not see.

Optional smoothing (``smooth_window`` > 1 frames, odd) replaces each good pose with a Gaussian-weighted
mean of the good poses around it (translations averaged, rotations by the quaternion mean).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class LabelGapError(ValueError):
    """An episode has frames without a pose for longer than the labeller may fill."""


@dataclass
class FilledTrack:
    """Every frame's pose (T, 4, 4) and how each came about.

    Attributes:
        poses: (T, 4, 4).
        source: per frame, ``"measured"``, ``"interpolated"`` or ``"held"``.
        gaps: (first, last) frame of each filled gap, inclusive.
    """

    poses: np.ndarray
    source: list[str]
    gaps: list[tuple[int, int]] = field(default_factory=list)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) of each run of True in a (T,) mask."""
    runs, start = [], None
    for i, value in enumerate(mask):
        if value and start is None:
            start = i
        if not value and start is not None:
            runs.append((start, i - 1))
            start = None
    if start is not None:
        runs.append((start, len(mask) - 1))
    return runs


def fill_gaps(poses: np.ndarray, good: np.ndarray, max_gap: int, what: str = "the track") -> FilledTrack:
    """Fill the frames where ``good`` (T,) is False from the good ones around them (see the module doc).

    Raises LabelGapError when no frame is good or a gap is longer than ``max_gap`` frames.
    """
    from scipy.spatial.transform import Rotation, Slerp

    poses, good = np.array(poses, np.float64), np.asarray(good, bool)
    n = len(good)
    if not good.any():
        raise LabelGapError(f"{what}: no frame has a pose (all {n} frames failed)")
    gaps = _runs(~good)
    long = [(a, b) for a, b in gaps if b - a + 1 > max_gap]
    if long:
        listed = ", ".join(f"{a}-{b}" if b > a else str(a) for a, b in long)
        raise LabelGapError(
            f"{what}: frames {listed} have no pose ({sum(b - a + 1 for a, b in long)} frames in gaps longer "
            f"than max_gap={max_gap}); the report lists why each failed. Re-initialise there (a given pose, "
            "a marker in view), raise --max_gap, or drop the episode"
        )
    source = ["measured" if g else "" for g in good]
    for a, b in gaps:
        if a == 0 or b == n - 1:
            anchor = b + 1 if a == 0 else a - 1
            poses[a : b + 1] = poses[anchor]
            source[a : b + 1] = ["held"] * (b - a + 1)
            continue
        lo, hi = a - 1, b + 1
        slerp = Slerp([lo, hi], Rotation.from_matrix(poses[[lo, hi], :3, :3]))
        frames = np.arange(a, b + 1)
        s = (frames - lo) / (hi - lo)
        poses[a : b + 1, :3, :3] = slerp(frames).as_matrix()
        poses[a : b + 1, :3, 3] = (1 - s)[:, None] * poses[lo, :3, 3] + s[:, None] * poses[hi, :3, 3]
        source[a : b + 1] = ["interpolated"] * (b - a + 1)
    return FilledTrack(poses, source, gaps)


def smooth(poses: np.ndarray, good: np.ndarray, window: int) -> np.ndarray:
    """Gaussian-weighted SE(3) mean of the good poses within ``window`` frames (odd, sigma = window / 4)."""
    from scipy.spatial.transform import Rotation

    poses, good = np.array(poses, np.float64), np.asarray(good, bool)
    if window <= 1:
        return poses
    if window % 2 == 0:
        raise ValueError(f"smooth_window must be odd (a window centred on the frame), got {window}")
    half, sigma = window // 2, window / 4.0
    out = poses.copy()
    for t in np.flatnonzero(good):
        idx = np.arange(max(0, t - half), min(len(poses), t + half + 1))
        idx = idx[good[idx]]
        w = np.exp(-0.5 * ((idx - t) / sigma) ** 2)
        out[t, :3, 3] = np.average(poses[idx, :3, 3], axis=0, weights=w)
        out[t, :3, :3] = Rotation.from_matrix(poses[idx, :3, :3]).mean(weights=w).as_matrix()
    return out
