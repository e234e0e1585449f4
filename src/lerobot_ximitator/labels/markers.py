"""Object poses from fiducial markers (ArUco / AprilTag) in calibrated colour images.

Detection and the marker's pose are OpenCV's (``cv2.aruco.ArucoDetector`` with sub-pixel corners,
``cv2.solvePnPGeneric`` with ``SOLVEPNP_IPPE_SQUARE``). A marker seen by several cameras gives one pose
per camera, fused by a weighted mean (rotations by ``scipy``'s quaternion mean), weights 1 / (0.1 px +
reprojection error)^2. A small square seen from afar has two nearly equally good poses mirrored about
its plane (IPPE returns both); where the second is not clearly worse (``ambiguity_ratio``), the one
nearer the previous frame's pose is kept.

With a depth image registered to the colour image (an RGB-D camera whose calibration names its colour
camera), the pose is refined with depth (:func:`refine_with_depth`): from the corners alone, a marker
20 pixels across is placed 1-2 cm off along the viewing ray (a quarter pixel of corner error is 1-2% of
its apparent size, and so of its distance), while the depth pixels on the marker give its plane to a
millimetre. The plane fixes the distance and the face's normal; the corners keep the in-plane angle.

The markers file (``meta/markers.json``, or ``--markers=``) names, per target object in the order of
``observation.object_pose``::

    {"dictionary": "DICT_4X4_50",
     "objects": [{"marker_id": 0, "size_m": 0.04, "marker_to_object": [[4 values], [..], [..], [0, 0, 0, 1]]}]}

``size_m`` is the side of the marker's black square; ``marker_to_object`` the marker's pose in the
object's frame (the frame the labels are poses of), OpenCV's marker frame: origin at the centre, x right
and y up as printed, z out of the face.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_ximitator.observation.depth import CameraCalibration
from lerobot_ximitator.observation.sticker import aruco_dictionary
from lerobot_ximitator.pose import check_rigid_np, mean_transform_np, rotation_angle_deg_np


@dataclass(frozen=True)
class MarkerSpec:
    """One object's marker: its id, the black square's side (m), its pose on the object (4x4)."""

    marker_id: int
    size_m: float
    marker_to_object: np.ndarray


@dataclass(frozen=True)
class MarkerSet:
    """The markers file: a dictionary and one :class:`MarkerSpec` per target object, in pose order."""

    dictionary: str
    objects: tuple[MarkerSpec, ...]


def parse_markers(data: Any, source: str = "the markers file") -> MarkerSet:
    """``{"dictionary": ..., "objects": [...]}`` -> :class:`MarkerSet`; errors say which entry is wrong."""
    if not isinstance(data, dict) or not isinstance(data.get("objects"), list) or not data["objects"]:
        raise ValueError(f'{source} must be {{"dictionary": "DICT_4X4_50", "objects": [{{"marker_id", "size_m", '
                         '"marker_to_object"}}, ...]}} with one object per pose in observation.object_pose')  # fmt: skip
    dictionary = str(data.get("dictionary", "DICT_4X4_50"))
    aruco_dictionary(dictionary)  # raises for an unknown name
    objects = []
    for k, entry in enumerate(data["objects"]):
        where = f"{source}, object {k}"
        try:
            marker_id, size = int(entry["marker_id"]), float(entry["size_m"])
            transform = np.asarray(entry.get("marker_to_object", np.eye(4).tolist()), np.float64)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(
                f"{where}: needs marker_id (int), size_m (metres) and marker_to_object (4x4): {e}"
            ) from e
        if not 0.0 < size < 1.0:
            raise ValueError(f"{where}: size_m={size} is not a marker's side in metres (0 < size_m < 1)")
        check_rigid_np(transform, f"{where}: marker_to_object")
        objects.append(MarkerSpec(marker_id, size, transform))
    ids = [m.marker_id for m in objects]
    if len(set(ids)) != len(ids):
        raise ValueError(f"{source}: every object needs its own marker id, got {ids}")
    return MarkerSet(dictionary, tuple(objects))


def load_markers(path: str | Path) -> MarkerSet:
    """Read a markers file (see the module doc)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"markers file {path} does not exist (docs/labels.md shows its format)")
    return parse_markers(json.loads(path.read_text()), str(path))


@dataclass
class MarkerObservation:
    """One object's pose from its marker in one frame.

    Attributes:
        pose: (4, 4) the object's pose in the base frame.
        reprojection_px: RMS distance of the marker's corners from their reprojection, fused over cameras.
        cameras: the cameras that saw it.
        side_px: the marker's mean side in pixels in the best view (small: far, less accurate).
    """

    pose: np.ndarray
    reprojection_px: float
    cameras: list[str] = field(default_factory=list)
    side_px: float = 0.0


CORNER_REFINEMENTS = ("none", "subpix", "contour", "apriltag")
"""ArUco's corner refinements, by the names ``cv2.aruco.CORNER_REFINE_*`` give them (lower case)."""


class MarkerEstimator:
    """Finds each object's marker in the colour images of the calibrated cameras.

    Args:
        markers: the markers file.
        calibration: ``{camera: CameraCalibration}`` (intrinsics and camera-to-base pose) of the cameras
            whose images are given to :meth:`estimate`; the images must have the calibrated size.
        max_reprojection_px: a detection whose corners reproject worse than this is dropped.
        ambiguity_ratio: IPPE's second pose counts as ambiguous when its reprojection error is below this
            times the first's; then the one nearer the previous pose is kept.
        min_side_px: markers smaller than this in an image are dropped (too few pixels to trust).
        corner_refinement: how ArUco refines the corners it found (``cv2.aruco.CORNER_REFINE_<name>``), or
            ``auto``: ``contour`` in the cameras whose pose is refined with depth (except as
            ``contour_axis_deg`` says), ``subpix`` in the others. Measured
            (``benchmarks/probes/marker_corners.txt``): ``contour`` (lines fitted to the square's edges)
            halves ``subpix``'s angle error (0.9 against 2.1 degrees median on a 12-pixel marker, 0.5
            against 1.3 at 19 pixels) but places the corners about half a pixel inwards, so that from the
            corners alone a 38-pixel marker is put 2 cm too far: with depth the distance comes from the
            depth plane and only the angle and the centre from the corners. ``apriltag`` is as accurate
            but finds fewer small markers.
        contour_axis_deg: ``auto`` keeps ``subpix`` corners for a marker with an edge within this angle of
            an image axis: ``contour`` fits its lines to the edge's pixel coordinates, so such a line
            snaps to a pixel column or row. On MetaWorld's door (upright, its marker's sides vertical in
            corner2's image) ``contour`` gave 1.3 degrees median against ``subpix``'s 0.5, which the 0.185 m
            from the marker to the door's origin made 5.1 mm against 1.9 (``docs/labels.md``).
    """

    def __init__(
        self,
        markers: MarkerSet,
        calibration: dict[str, CameraCalibration],
        max_reprojection_px: float = 2.0,
        ambiguity_ratio: float = 3.0,
        min_side_px: float = 8.0,
        corner_refinement: str = "auto",
        contour_axis_deg: float = 5.0,
    ) -> None:
        import cv2

        if corner_refinement not in ("auto", *CORNER_REFINEMENTS):
            raise ValueError(
                f"corner_refinement must be 'auto' or one of {CORNER_REFINEMENTS}, got {corner_refinement!r}"
            )
        self.markers, self.calibration = markers, calibration
        self.max_reprojection_px, self.ambiguity_ratio, self.min_side_px = (
            max_reprojection_px, ambiguity_ratio, min_side_px,
        )  # fmt: skip
        self.corner_refinement, self.contour_axis_deg = corner_refinement, contour_axis_deg
        self._detectors = {}
        for name in {"contour", "subpix"} if corner_refinement == "auto" else {corner_refinement}:
            params = cv2.aruco.DetectorParameters()
            params.cornerRefinementMethod = getattr(cv2.aruco, f"CORNER_REFINE_{name.upper()}")
            self._detectors[name] = cv2.aruco.ArucoDetector(aruco_dictionary(markers.dictionary), params)
        self._by_id = {m.marker_id: k for k, m in enumerate(markers.objects)}

    def _detect(self, grey: np.ndarray, with_depth: bool) -> tuple[list[np.ndarray], list[int]]:
        """The markers in one grey image: each one's four corners (4, 2) and its id."""
        name = self.corner_refinement
        if name == "auto":
            name = "contour" if with_depth else "subpix"
        corners, ids, _ = self._detectors[name].detectMarkers(grey)
        corners, ids = list(corners), [] if ids is None else [int(i) for i in ids.reshape(-1)]
        if self.corner_refinement != "auto" or name != "contour":
            return corners, ids
        snapped = [k for k, c in enumerate(corners) if edge_axis_deg(c) < self.contour_axis_deg]
        if snapped:
            # ArUco finds the same squares whatever the refinement: subpix's corners for the snapped ones
            fine, fine_ids, _ = self._detectors["subpix"].detectMarkers(grey)
            by_id = {} if fine_ids is None else dict(zip(fine_ids.reshape(-1).tolist(), fine, strict=True))
            for k in snapped:
                corners[k] = by_id.get(ids[k], corners[k])
        return corners, ids

    def estimate(
        self,
        images: dict[str, np.ndarray],
        previous: list[np.ndarray | None] | None = None,
        depths: dict[str, np.ndarray] | None = None,
    ) -> list[MarkerObservation | None]:
        """Per object, its pose from the cameras that see its marker, or None where none does.

        Args:
            images: ``{camera: image}``, (H, W, 3) or (3, H, W), uint8 or float in [0, 1], or (H, W) grey.
            previous: per object, the last known pose (4x4) to settle IPPE's mirror ambiguity, or None.
            depths: ``{camera: depth (H, W)}`` in the calibration's ``depth_unit_m``, registered to that
                camera's image, for the cameras whose poses are refined with depth.
        """
        import cv2

        views: list[list[tuple[np.ndarray, float, str, float]]] = [[] for _ in self.markers.objects]
        for name, image in images.items():
            calib = self.calibration[name]
            grey = to_grey_uint8(image, name)
            if grey.shape != (calib.height, calib.width):
                raise ValueError(f"image of camera {name!r} is {grey.shape[1]}x{grey.shape[0]}, its calibration "
                                 f"{calib.width}x{calib.height}: calibrate at the recorded resolution")  # fmt: skip
            corners, ids = self._detect(grey, with_depth=depths is not None and name in depths)
            k_mat = np.array([[calib.fx, 0, calib.cx], [0, calib.fy, calib.cy], [0, 0, 1]], np.float64)
            cam_to_base = np.asarray(calib.camera_to_base, np.float64)
            for c, marker_id in zip(corners, ids, strict=True):
                k = self._by_id.get(marker_id)
                if k is None:
                    continue
                spec = self.markers.objects[k]
                img_pts = c.reshape(4, 2).astype(np.float64)
                side = side_px(img_pts)
                if side < self.min_side_px:
                    continue
                h = spec.size_m / 2.0
                obj_pts = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], np.float64)
                n, rvecs, tvecs, errs = cv2.solvePnPGeneric(
                    obj_pts, img_pts, k_mat, None, flags=cv2.SOLVEPNP_IPPE_SQUARE
                )
                if n == 0:
                    continue
                errs = np.asarray(errs, np.float64).reshape(-1)
                # IPPE can return a NaN second solution (a marker seen nearly edge-on): drop it here, since
                # every comparison with NaN is False and it would pass the checks below
                finite = [
                    i for i in range(int(n)) if np.isfinite(errs[i]) and np.isfinite(rvecs[i]).all()
                    and np.isfinite(tvecs[i]).all()
                ]  # fmt: skip
                if not finite:
                    continue
                rvecs, tvecs, errs = [rvecs[i] for i in finite], [tvecs[i] for i in finite], errs[finite]
                candidates = []
                for rvec, tvec in zip(rvecs, tvecs, strict=True):
                    marker_to_cam = np.eye(4)
                    marker_to_cam[:3, :3] = cv2.Rodrigues(rvec)[0]
                    marker_to_cam[:3, 3] = np.asarray(tvec).reshape(3)
                    candidates.append(cam_to_base @ marker_to_cam @ np.linalg.inv(spec.marker_to_object))
                pick = 0
                prev = previous[k] if previous is not None else None
                if (
                    len(candidates) > 1
                    and prev is not None
                    and errs[1] < self.ambiguity_ratio * max(errs[0], 1e-3)
                ):
                    pick = int(np.argmin([rotation_angle_deg_np(prev, c) for c in candidates[:2]]))
                if errs[pick] > self.max_reprojection_px:
                    continue
                pose = candidates[pick]
                if depths is not None and name in depths:
                    # both IPPE poses: the plane from depth tells the mirrored one apart
                    in_cam = [np.linalg.inv(cam_to_base) @ c @ spec.marker_to_object for c in candidates]
                    refined = refine_with_depth(in_cam, img_pts, depths[name], calib)
                    if refined is None:
                        continue  # no depth on the marker: an occluded or mis-detected square
                    pose = cam_to_base @ refined @ np.linalg.inv(spec.marker_to_object)
                views[k].append((pose, float(errs[pick]), name, side))
        out: list[MarkerObservation | None] = []
        for seen in views:
            if not seen:
                out.append(None)
                continue
            weights = np.array([1.0 / (0.1 + err) ** 2 for _, err, _, _ in seen])
            pose = mean_transform_np(np.stack([p for p, _, _, _ in seen]), weights)
            err = float(np.sqrt(np.average([e * e for _, e, _, _ in seen], weights=weights)))
            out.append(MarkerObservation(pose, err, [s[2] for s in seen], max(s[3] for s in seen)))
        return out


def edge_axis_deg(corners_px: np.ndarray) -> float:
    """How near a marker's nearest edge lies to an image axis, in degrees (0: along a row or a column)."""
    corners_px = np.asarray(corners_px, np.float64).reshape(4, 2)
    edges = np.roll(corners_px, -1, axis=0) - corners_px
    angles = np.degrees(np.arctan2(edges[:, 1], edges[:, 0])) % 90.0
    return float(np.min(np.minimum(angles, 90.0 - angles)))


def side_px(corners_px: np.ndarray) -> float:
    """A marker's mean side in pixels, from its four image corners (4, 2)."""
    corners_px = np.asarray(corners_px, np.float64).reshape(4, 2)
    return float(np.mean(np.linalg.norm(corners_px - np.roll(corners_px, 1, axis=0), axis=1)))


def refine_with_depth(
    candidates: list[np.ndarray],
    corners_px: np.ndarray,
    depth: np.ndarray,
    calib: CameraCalibration,
    inlier_m: float = 0.003,
    min_pixels: int = 12,
) -> np.ndarray | None:
    """The marker's pose in the camera (4x4) with its plane from the depth pixels inside its corners.

    The plane (a least-squares fit, refitted on the pixels within ``inlier_m`` of the first) gives the
    normal (the marker's z) and, where the ray through the marker's centre meets it, the position; of
    the corners' ``candidates`` (marker-to-camera 4x4, IPPE's two mirrored solutions), the one whose z is
    nearest that normal gives the in-plane x axis. None when fewer than ``min_pixels`` depth pixels remain
    (the marker's face has no depth: occluded, or not the face the depth sees).
    """
    import cv2

    candidates = [c for c in candidates if np.isfinite(c).all()]
    if not candidates:
        return None
    h, w = depth.shape[-2:]
    mask = np.zeros((h, w), np.uint8)
    centre = corners_px.mean(axis=0)
    inner = centre + 0.8 * (corners_px - centre)  # away from the edges, where depth mixes two surfaces
    cv2.fillConvexPoly(mask, np.round(inner).astype(np.int32), 1)
    rows, cols = np.nonzero(mask)
    z = np.asarray(depth, np.float64).reshape(h, w)[rows, cols] * calib.depth_unit_m
    ok = z > 0
    if ok.sum() < min_pixels:
        return None
    pts = np.stack(
        [(cols[ok] - calib.cx) / calib.fx * z[ok], (rows[ok] - calib.cy) / calib.fy * z[ok], z[ok]], 1
    )
    total = len(pts)
    for _ in range(2):
        origin = pts.mean(axis=0)
        normal = np.linalg.svd(pts - origin, full_matrices=False)[2][2]
        near = np.abs((pts - origin) @ normal) <= inlier_m
        if near.sum() < min_pixels:
            return None
        pts = pts[near]
    if len(pts) < 0.7 * total:
        return None  # the square's depth is not one plane: something covers part of it, or it is no marker
    origin = pts.mean(axis=0)
    normal = np.linalg.svd(pts - origin, full_matrices=False)[2][2]
    if normal @ origin > 0:
        normal = -normal  # the marker's z points out of the face, towards the camera
    # the marker's centre: where its diagonals cross in the image (a projective map keeps that point)
    p0, p1, p2, p3 = np.hstack([corners_px, np.ones((4, 1))])
    centre_px = np.cross(np.cross(p0, p2), np.cross(p1, p3))
    u, v = centre_px[0] / centre_px[2], centre_px[1] / centre_px[2]
    ray = np.array([(u - calib.cx) / calib.fx, (v - calib.cy) / calib.fy, 1.0])
    if abs(normal @ ray) < 1e-6:
        return None
    # the in-plane angle from the corners' pose (fitting the four corners again on the plane was worse:
    # measured 3.9 deg against 0.3 on a 20-pixel marker seen at a slant)
    marker_to_cam = max(candidates, key=lambda c: float(c[:3, 2] @ normal))
    x = marker_to_cam[:3, 0] - (marker_to_cam[:3, 0] @ normal) * normal
    if not np.linalg.norm(x) > 0.5:  # (NaN-safe) the corners' x lies within 30 deg of the depth's normal:
        return None  # the square the corners see is not the plane the depth sees
    x /= np.linalg.norm(x)
    out = np.eye(4)
    out[:3, :3] = np.stack([x, np.cross(normal, x), normal], axis=1)
    out[:3, 3] = (normal @ origin) / (normal @ ray) * ray
    return out


def to_grey_uint8(image: np.ndarray, camera: str = "") -> np.ndarray:
    """A colour image as LeRobot or a camera gives it -> (H, W) uint8 grey."""
    import cv2

    image = np.asarray(image)
    if image.ndim == 3 and image.shape[0] in (1, 3) and image.shape[-1] not in (1, 3):
        image = np.moveaxis(image, 0, -1)  # LeRobot's decoded (C, H, W)
    if image.dtype != np.uint8:
        if image.size and (np.nanmin(image) < 0.0 or np.nanmax(image) > 1.0):
            raise ValueError(
                f"image of camera {camera!r}: float images must lie in [0, 1]; give uint8 or [0, 1]"
            )
        image = np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)
    if image.ndim == 3 and image.shape[-1] == 1:
        image = image[..., 0]
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    if image.ndim != 2:
        raise ValueError(
            f"image of camera {camera!r} has shape {image.shape}: expected (H, W, 3), (3, H, W) or (H, W)"
        )
    return image
