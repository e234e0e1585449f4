"""A printed fiducial marker stuck on an object, drawn into a simulated camera's image.

The labelling tool (:mod:`lerobot_ximitator.labels`) finds object poses from ArUco markers on the
objects in a dataset's colour images. To measure it against the simulator's true poses, a recording
needs such a sticker: :func:`draw_sticker` draws the marker (with its white margin) onto a rendered
RGB image where the object's face is, as a pinhole camera sees a flat square glued on that face, and
hides it wherever the rendered depth shows something nearer (the gripper passing in front) or the face
looks away from the camera. The depth image is left as it is (a sticker has no thickness).

Conventions are OpenCV's, as :mod:`cv2.aruco` detects them: the marker frame has its origin at the
marker's centre, x to the right and y up as printed, z out of the face; ``size_m`` is the side of the
black square (OpenCV's ``markerLength``), the white margin (``margin_cells`` cells wide) is extra.
"""

from __future__ import annotations

import numpy as np

from lerobot_ximitator.observation.camera import Intrinsics


def aruco_dictionary(name: str):
    """``cv2.aruco`` dictionary by its name (``"DICT_4X4_50"``, ``"DICT_APRILTAG_36h11"``, ...)."""
    import cv2

    if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise ValueError(f"unknown marker dictionary {name!r}; OpenCV's: {known}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def marker_image(dictionary: str, marker_id: int, cell_px: int = 16, margin_cells: int = 1) -> np.ndarray:
    """The printed sticker: the marker's black square plus a white margin, uint8 grey (S, S).

    ``S = (bits + 2 + 2 * margin_cells) * cell_px`` (the black border is one cell wide).
    """
    import cv2

    d = aruco_dictionary(dictionary)
    bits = int(d.markerSize)
    if not 0 <= marker_id < d.bytesList.shape[0]:
        raise ValueError(f"marker id {marker_id} is not in {dictionary} (ids 0..{d.bytesList.shape[0] - 1})")
    inner = cv2.aruco.generateImageMarker(d, marker_id, (bits + 2) * cell_px)
    return np.pad(inner, margin_cells * cell_px, constant_values=255)


def sticker_side_m(dictionary: str, size_m: float, margin_cells: int = 1) -> float:
    """The whole sticker's side (black square of ``size_m`` plus the white margins), metres."""
    bits = int(aruco_dictionary(dictionary).markerSize)
    return size_m * (bits + 2 + 2 * margin_cells) / (bits + 2)


def draw_sticker(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: Intrinsics,
    camera_to_world: np.ndarray,
    marker_to_world: np.ndarray,
    sticker: np.ndarray,
    side_m: float,
    depth_tol_m: float = 0.004,
    supersample: int = 8,
) -> tuple[np.ndarray, int]:
    """Draw ``sticker`` (S, S) uint8 grey, a square of ``side_m`` centred on the marker frame, into ``rgb``.

    Args:
        rgb: (H, W, 3) uint8, the rendered colour image (not changed; a copy is returned).
        depth_m: (H, W) metric depth of the same render, registered to ``rgb``.
        intrinsics: the camera's pinhole (OpenCV convention, the image as ``rgb`` shows it).
        camera_to_world, marker_to_world: 4x4 poses (the camera's in OpenCV's frame).
        sticker: the printed image (:func:`marker_image`); its row 0 is the top (+y) edge.
        side_m: the sticker's side in metres (:func:`sticker_side_m`).
        depth_tol_m: a pixel shows the sticker unless the render there is nearer than the sticker's
            plane by more than this (the face under the sticker is at the plane itself).
        supersample: each pixel's value is the mean of ``supersample`` x ``supersample`` samples over its
            area, as a camera's pixel integrates the light on it. With one sample per pixel (1) the
            marker's edges snap to the pixel grid, and a small marker is found less often: 48 of 60
            against 57 of 60 at 12 pixels across (``benchmarks/probes/marker_corners.txt``).

    Returns:
        (the image with the sticker, how many pixels show it).
    """
    h, w = rgb.shape[:2]
    cam_from_marker = np.linalg.inv(np.asarray(camera_to_world, np.float64)) @ np.asarray(marker_to_world)
    r, t = cam_from_marker[:3, :3], cam_from_marker[:3, 3]
    if t @ r[:, 2] >= 0.0:  # the face's normal points away from the camera: its back is seen
        return rgb.copy(), 0
    half = side_m / 2.0
    corners = np.array([[-half, half, 0.0], [half, half, 0.0], [half, -half, 0.0], [-half, -half, 0.0]])
    cam = corners @ r.T + t
    if (cam[:, 2] <= 1e-3).any():
        return rgb.copy(), 0
    k = intrinsics
    px = np.stack([k.fx * cam[:, 0] / cam[:, 2] + k.cx, k.fy * cam[:, 1] / cam[:, 2] + k.cy], axis=1)
    warped, cover = _warp_supersampled(sticker, px, w, h, supersample)
    rows, cols = np.nonzero(cover > 0.0)
    if rows.size == 0:
        return rgb.copy(), 0
    # depth of the sticker's plane along each covered pixel's ray (z = 1 rays): z = (n . t) / (n . ray)
    normal = r[:, 2]
    rays = np.stack([(cols - k.cx) / k.fx, (rows - k.cy) / k.fy, np.ones(rows.size)], axis=1)
    z_plane = (normal @ t) / (rays @ normal)
    rendered = np.asarray(depth_m, np.float64)[rows, cols]
    shown = rendered >= z_plane - depth_tol_m
    rows, cols = rows[shown], cols[shown]
    # warpPerspective fills outside the square with 0, so ``warped`` is already weighted by the
    # coverage at the edges (premultiplied): blend the render in with the rest.
    alpha = cover[rows, cols][:, None]
    out = rgb.copy()
    out[rows, cols] = (
        np.clip(warped[rows, cols][:, None] + (1.0 - alpha) * out[rows, cols], 0, 255)
        .round()
        .astype(np.uint8)
    )
    return out, int(rows.size)


def _warp_supersampled(
    sticker: np.ndarray, corners_px: np.ndarray, width: int, height: int, supersample: int
) -> tuple[np.ndarray, np.ndarray]:
    """The sticker warped onto the image's pixels at ``corners_px`` (4, 2), area-averaged.

    Returns (value, coverage), both (height, width) float32: the sticker's grey premultiplied by the
    fraction of each pixel it covers, and that fraction. Only the sticker's bounding box is rendered,
    at ``supersample`` times the resolution, then averaged down in blocks (``cv2.INTER_AREA``).
    """
    import cv2

    if supersample < 1:
        raise ValueError(f"supersample must be >= 1, got {supersample}")
    value = np.zeros((height, width), np.float32)
    cover = np.zeros((height, width), np.float32)
    x0 = max(int(np.floor(corners_px[:, 0].min())) - 1, 0)
    y0 = max(int(np.floor(corners_px[:, 1].min())) - 1, 0)
    x1 = min(int(np.ceil(corners_px[:, 0].max())) + 2, width)
    y1 = min(int(np.ceil(corners_px[:, 1].max())) + 2, height)
    if x1 <= x0 or y1 <= y0:
        return value, cover
    # a sticker that fills much of the image has edges many pixels long, where the grid's steps average
    # out: fewer samples keep the fine image within about 4 M pixels
    k = max(1, min(supersample, int(np.sqrt(4e6 / ((x1 - x0) * (y1 - y0))))))
    # sub-pixel (a, b) of the box has its centre at image x = x0 + (b + 0.5) / k - 0.5 (pixel centres at
    # integers): so the box's sub-pixel coordinates are b = (x - x0 + 0.5) * k - 0.5
    to_box = np.array([[k, 0.0, (0.5 - x0) * k - 0.5], [0.0, k, (0.5 - y0) * k - 0.5], [0.0, 0.0, 1.0]])
    s = sticker.shape[0]
    src = np.array([[-0.5, -0.5], [s - 0.5, -0.5], [s - 0.5, s - 0.5], [-0.5, s - 0.5]], np.float32)
    homography = to_box @ cv2.getPerspectiveTransform(src, corners_px.astype(np.float32))
    size = ((x1 - x0) * k, (y1 - y0) * k)
    fine = cv2.warpPerspective(sticker.astype(np.float32), homography, size, flags=cv2.INTER_LINEAR)
    fine_cover = cv2.warpPerspective(np.ones((s, s), np.float32), homography, size, flags=cv2.INTER_LINEAR)
    box = (x1 - x0, y1 - y0)
    value[y0:y1, x0:x1] = cv2.resize(fine, box, interpolation=cv2.INTER_AREA)
    cover[y0:y1, x0:x1] = cv2.resize(fine_cover, box, interpolation=cv2.INTER_AREA)
    return value, cover
