"""Camera geometry, written once: pixel rays, depth to points, the crop box, goal-marker pixels.

Pure NumPy, no simulator: the observation builder (:mod:`.builder`) makes every simulated cloud with
these functions, and a real RGB-D camera's cloud must come from the same ones, so that a policy sees
the same kind of points in simulation and on a robot.

Conventions (MuJoCo's): a camera looks along -z with y up; image row v grows downwards; pixel centres
are at integer coordinates, so the principal point of an H x W image is ``((W-1)/2, (H-1)/2)``.
"""

from __future__ import annotations

import numpy as np


def camera_focal_px(fovy_deg: float, height: int) -> float:
    """Focal length in pixels of a MuJoCo camera: ``f = 0.5 * H / tan(fovy / 2)`` (square pixels)."""
    return 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)


def pixel_rays(height: int, width: int, fovy_deg: float, offset_px: float = 0.0) -> np.ndarray:
    """Camera-frame points at unit depth for every pixel, row-major: (H*W, 3) float64.

    MuJoCo cameras look along -z with y up; image row v grows downwards, so
    ``p_cam = [(u - cx) z / f, -(v - cy) z / f, -z]`` with ``cx = (W-1)/2, cy = (H-1)/2`` (pixel centres).
    ``offset_px`` moves the principal point by that many pixels on both axes (0.5: DP3's ``(W/2, H/2)``).
    """
    f = camera_focal_px(fovy_deg, height)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    cx, cy = (width - 1) / 2.0 + offset_px, (height - 1) / 2.0 + offset_px
    rays = np.stack([(u - cx) / f, -(v - cy) / f, -np.ones_like(u)], axis=-1)
    return rays.reshape(-1, 3)


def depth_to_world_points(
    depth: np.ndarray, rays: np.ndarray, cam_xpos: np.ndarray, cam_xmat: np.ndarray
) -> np.ndarray:
    """Unproject a metric depth image (H, W) to world-frame points (H*W, 3) float64.

    ``rays`` comes from :func:`pixel_rays`; ``cam_xpos`` (3,) and ``cam_xmat`` (9,) or (3, 3) are the
    camera's world pose from ``data.cam_xpos`` / ``data.cam_xmat``:
    ``p_world = p_cam @ R.T + t``.
    """
    p_cam = rays * depth.reshape(-1, 1).astype(np.float64)
    return p_cam @ np.asarray(cam_xmat, dtype=np.float64).reshape(3, 3).T + np.asarray(cam_xpos, np.float64)


def crop_mask(
    points: np.ndarray, lo: np.ndarray, hi: np.ndarray, rotation: np.ndarray | None = None
) -> np.ndarray:
    """Boolean (N,) mask of the points (N, >=3) inside the box ``lo <= q <= hi``, ``q = R xyz``.

    ``rotation`` R (3, 3) turns the points into the crop frame first (an oriented box); None = identity.
    """
    xyz = points[:, :3]
    if rotation is not None:
        xyz = xyz @ np.asarray(rotation, dtype=np.float64).T
    return np.all((xyz >= lo) & (xyz <= hi), axis=1)


def sphere_pixel_mask(
    rays_world: np.ndarray,
    depth: np.ndarray,
    cam_pos: np.ndarray,
    center: np.ndarray,
    radius: float,
    tol: float,
) -> np.ndarray:
    """Boolean (H*W,) mask of the pixels that show a sphere (a visible, unoccluded part of it).

    ``rays_world`` (H*W, 3) are the pixel rays in the world frame at unit depth (``R_cam @ ray_cam``),
    ``depth`` (H, W) the rendered metric depth. A pixel shows the sphere when its ray meets the sphere and
    the rendered depth there equals the nearer intersection within ``tol`` (m): nearer means something
    occludes it, farther that the ray misses the drawn (tessellated) sphere at its silhouette.
    """
    oc = np.asarray(center, np.float64) - np.asarray(cam_pos, np.float64)
    a = np.einsum("ij,ij->i", rays_world, rays_world)
    b = rays_world @ oc
    c = float(oc @ oc) - radius * radius
    disc = b * b - a * c
    hit = disc >= 0.0
    z_hit = np.full(a.shape, np.inf)
    z_hit[hit] = (b[hit] - np.sqrt(disc[hit])) / a[hit]
    return hit & (z_hit > 0.0) & (np.abs(depth.reshape(-1).astype(np.float64) - z_hit) <= tol)
