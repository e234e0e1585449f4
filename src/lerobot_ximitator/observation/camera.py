"""Camera geometry, written once: pixel rays, depth to points, the crop box, goal-marker pixels.

Pure NumPy, no simulator. The simulators' observation builder (:mod:`.builder`) and the real-camera
depth step (:mod:`.depth`) make every cloud with these functions, so a policy sees the same kind of
points in simulation and on a robot.

A camera is a pinhole (:class:`Intrinsics`): pixel (u, v) has its centre at integer coordinates (column
u, row v growing downwards) and looks along the ray ``[(u - cx) / fx, (v - cy) / fy, 1]`` in OpenCV's
camera frame (x right, y down, z forward), which real cameras (RealSense, OpenCV calibration) use.
A MuJoCo camera is the pinhole ``fx = fy = 0.5 H / tan(fovy / 2)``, ``(cx, cy) = ((W-1)/2, (H-1)/2)``
in MuJoCo's camera frame (x right, y up, looking along -z): OpenCV's frame with y and z negated
(:data:`MUJOCO_FROM_OPENCV`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MUJOCO_FROM_OPENCV = np.diag([1.0, -1.0, -1.0])
"""A MuJoCo camera's frame (y up, looking along -z) from OpenCV's (y down, looking along +z)."""


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera: image size and intrinsics in pixels (OpenCV's convention, see the module doc)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def mujoco(cls, fovy_deg: float, height: int, width: int, offset_px: float = 0.0) -> Intrinsics:
        """A MuJoCo camera of vertical field of view ``fovy_deg`` rendered at ``height`` x ``width``.

        ``offset_px`` moves the principal point by that many pixels on both axes (0.5: DP3's ``(W/2, H/2)``).
        """
        f = camera_focal_px(fovy_deg, height)
        return cls(width, height, f, f, (width - 1) / 2.0 + offset_px, (height - 1) / 2.0 + offset_px)

    def rays(self) -> np.ndarray:
        """OpenCV camera-frame points at unit depth (z = 1) for every pixel, row-major: (H*W, 3) float64."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64)
        rays = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)
        return rays.reshape(-1, 3)


def camera_focal_px(fovy_deg: float, height: int) -> float:
    """Focal length in pixels of a MuJoCo camera: ``f = 0.5 * H / tan(fovy / 2)`` (square pixels)."""
    return 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)


def pixel_rays(height: int, width: int, fovy_deg: float, offset_px: float = 0.0) -> np.ndarray:
    """MuJoCo camera-frame points at unit depth for every pixel, row-major: (H*W, 3) float64.

    ``p_cam = [(u - cx) z / f, -(v - cy) z / f, -z]``: :meth:`Intrinsics.rays` of :meth:`Intrinsics.mujoco`
    turned into MuJoCo's camera frame (the sign flips are exact, so both conventions give the same bits).
    """
    return Intrinsics.mujoco(fovy_deg, height, width, offset_px).rays() * np.diag(MUJOCO_FROM_OPENCV)


def depth_to_points(
    depth: np.ndarray,
    rays: np.ndarray | tuple[np.ndarray, np.ndarray, np.ndarray],
    rotation: np.ndarray,
    translation: np.ndarray,
) -> np.ndarray:
    """Unproject a metric depth image (H, W) (or depths (N,)) along ``rays``: (N, 3) float64.

    ``rays`` (N, 3), or its three columns (each (N,)), which gather faster from a mask.
    ``rotation`` (3, 3) (or 9 values, row-major) and ``translation`` (3,) are the camera's pose in the
    output frame, for rays in the camera's own frame: ``p = R (ray * z) + t``. Written column by column
    (no matmul): a point gets the same bits whether it is unprojected alone or with the whole image,
    and a 640x480 image takes a fifth of the time a (N, 3) @ (3, 3) product takes here.
    """
    z = np.asarray(depth).reshape(-1).astype(np.float64)
    rot = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    pos = np.asarray(translation, dtype=np.float64)
    columns = rays if isinstance(rays, tuple) else (rays[:, 0], rays[:, 1], rays[:, 2])
    cam = [c * z for c in columns]
    out = np.empty((z.shape[0], 3), dtype=np.float64)
    for i in range(3):
        out[:, i] = rot[i, 0] * cam[0] + rot[i, 1] * cam[1] + rot[i, 2] * cam[2] + pos[i]
    return out


def depth_to_world_points(
    depth: np.ndarray, rays: np.ndarray, cam_xpos: np.ndarray, cam_xmat: np.ndarray
) -> np.ndarray:
    """A MuJoCo camera's metric depth image (H, W) -> world-frame points (H*W, 3) float64.

    ``rays`` from :func:`pixel_rays`; ``cam_xpos`` (3,) and ``cam_xmat`` (9,) or (3, 3) are the camera's
    world pose from ``data.cam_xpos`` / ``data.cam_xmat`` (:func:`depth_to_points`).
    """
    return depth_to_points(depth, rays, cam_xmat, cam_xpos)


def crop_mask(
    points: np.ndarray, lo: np.ndarray, hi: np.ndarray, rotation: np.ndarray | None = None
) -> np.ndarray:
    """Boolean (N,) mask of the points (N, >=3) inside the box ``lo <= q <= hi``, ``q = R xyz``.

    ``rotation`` R (3, 3) turns the points into the crop frame first (an oriented box); None = identity.
    """
    xyz = points[:, :3]
    if rotation is not None:
        xyz = xyz @ np.asarray(rotation, dtype=np.float64).T
    keep = (xyz[:, 0] >= lo[0]) & (xyz[:, 0] <= hi[0])
    for i in (1, 2):  # column by column: no (N, 3) temporaries
        keep &= (xyz[:, i] >= lo[i]) & (xyz[:, i] <= hi[i])
    return keep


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
