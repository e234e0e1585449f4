"""Point sampling, written once: farthest point sampling to exactly P points, with an optional reserve.

Deterministic (FPS starts at index 0; fewer than P points repeat cyclically), so a cloud is a function of
the depth image it came from.
"""

from __future__ import annotations

import fpsample
import numpy as np


def sample_indices(xyz: np.ndarray, num_points: int, bucket_height: int = 5) -> np.ndarray:
    """Indices (num_points,) int64 into the N points ``xyz`` (N, >=3) that :func:`sample_points` keeps.

    N > P: farthest point sampling on xyz (``fpsample.bucket_fps_kdline_sampling``, start index 0).
    N <= P: every index, repeated cyclically to fill P. N == 0: an empty array (the caller pads).
    """
    n = xyz.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if n <= num_points:
        return np.resize(np.arange(n, dtype=np.int64), num_points)
    pts = np.ascontiguousarray(xyz[:, :3], dtype=np.float32)
    # fpsample needs 2**h <= N; small sets (e.g. the ~20 goal-marker points) get a shallower tree.
    h = min(bucket_height, max(1, int(np.log2(n))))
    idx = fpsample.bucket_fps_kdline_sampling(pts, num_points, h=h, start_idx=0)
    return np.asarray(idx, dtype=np.int64)


def sample_points(points: np.ndarray, num_points: int, bucket_height: int = 5) -> np.ndarray:
    """Reduce (N, C) points to exactly (num_points, C), deterministically.

    N > P: farthest point sampling on xyz (``fpsample.bucket_fps_kdline_sampling``, start index 0).
    N <= P: all points, then repeated cyclically to fill P rows. N == 0: P rows of zeros.
    """
    if points.shape[0] == 0:
        return np.zeros((num_points, points.shape[1]), dtype=points.dtype)
    return points[sample_indices(points, num_points, bucket_height)]


def sample_with_reserve(
    xyz: np.ndarray, reserved: np.ndarray, num_points: int, num_reserved: int, bucket_height: int = 5
) -> np.ndarray:
    """Indices (num_points,) int64 into the N points ``xyz`` (N, >=3), keeping some of the ``reserved`` ones.

    ``reserved`` is a boolean (N,) mask (e.g. the goal-marker pixels). With N <= P every point is kept
    (repeated cyclically, as :func:`sample_indices`). Otherwise ``k = min(num_reserved, #reserved)``
    reserved points (FPS among them if there are more) come last, after ``P - k`` points sampled by FPS
    from the others; if the others are fewer than ``P - k``, more reserved points fill the gap. Plain FPS
    of the whole cloud gives a 2 cm sphere 0-2 of 512 points, because FPS spreads the points evenly over
    the ~1 m^2 of visible surface.
    """
    n = xyz.shape[0]
    res_idx = np.flatnonzero(reserved)
    if n <= num_points or num_reserved == 0 or res_idx.size == 0:
        return sample_indices(xyz, num_points, bucket_height)
    rest_idx = np.flatnonzero(~reserved)
    k = max(min(num_reserved, res_idx.size), num_points - rest_idx.size)
    chosen_res = res_idx[sample_indices(xyz[res_idx], k, bucket_height)] if k < res_idx.size else res_idx
    chosen_rest = rest_idx[sample_indices(xyz[rest_idx], num_points - k, bucket_height)]
    return np.concatenate([chosen_rest, chosen_res])
