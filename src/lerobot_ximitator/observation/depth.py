"""Depth images of calibrated cameras -> one point cloud in the robot's base frame.

What a LeRobot RGB-D robot or dataset gives (``observation.images.<cam>_depth``: depth in millimetres,
or metres) becomes what the 3-D policies read (``observation.point_cloud`` (P, 3), or (P, 6) with the
colour of a camera registered to the depth image), with the same geometry (:mod:`.camera`), crop and
farthest point sampling (:mod:`.sampling`) as the simulators' clouds.

LeRobot keeps no camera calibration, so it comes from a small JSON file (:func:`load_calibration`)::

    {"cameras": {
        "front": {"width": 640, "height": 480, "fx": 605.1, "fy": 604.8, "cx": 318.2, "cy": 244.9,
                  "camera_to_base": [[...4 values...], [...], [...], [0, 0, 0, 1]],
                  "depth_unit_m": 0.001, "color": "front"}
    }}

``camera_to_base`` is the camera's pose in the robot's base frame (the frame of the actions and of
``observation.object_pose``), for OpenCV's camera frame (x right, y down, z forward: what RealSense's
and OpenCV's calibrations give). ``depth_unit_m`` is the depth value's unit in metres (0.001: LeRobot's
millimetres). ``color`` names the colour camera whose image is registered pixel for pixel to this
depth image (same size), used for xyz + rgb clouds; omit it for xyz.

Bad input is an error that names the camera and the fix, never a silently empty or wrong cloud: a
depth image of another size than its calibration, NaN or infinite depth, a camera with no valid depth
(all zero or out of range: a covered lens, an unplugged camera), a missing camera.
A crop that keeps no point gives P rows of zeros, as the simulators' builder does (the policies refuse
such a cloud with their own message).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_ximitator.observation.camera import Intrinsics, crop_mask, depth_to_points
from lerobot_ximitator.observation.sampling import sample_indices
from lerobot_ximitator.pose import check_rigid_np

DEPTH_SUFFIX = "_depth"
"""LeRobot names a depth camera's image ``<camera>_depth`` (``RealSenseCameraConfig(use_depth=True)``)."""


MAX_DEPTH_MM = 65535


def depth_to_millimetres(depth_m: np.ndarray) -> np.ndarray:
    """Metric depth (float, metres) -> uint16 millimetres as an RGB-D camera reports it: rounded, and 0
    (no measurement) where it is not finite or beyond 65.535 m (the far plane, the sky)."""
    mm = np.rint(np.asarray(depth_m, np.float64) * 1000.0)
    mm[~np.isfinite(mm) | (mm > MAX_DEPTH_MM) | (mm < 0)] = 0
    return mm.astype(np.uint16)


@dataclass(frozen=True)
class CameraCalibration:
    """One depth camera: its pinhole intrinsics, its pose in the base frame, its depth unit.

    Attributes:
        width, height: image size in pixels (the depth image's).
        fx, fy, cx, cy: intrinsics in pixels, OpenCV's convention.
        camera_to_base: 4x4 pose of the camera (OpenCV frame) in the robot's base frame, row-major lists.
        depth_unit_m: metres per depth value (0.001 for millimetres).
        color: the colour camera registered to this depth image (same size), or None.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    camera_to_base: list[list[float]]
    depth_unit_m: float = 0.001
    color: str | None = None

    def __post_init__(self) -> None:
        check_rigid_np(self.camera_to_base, "camera_to_base")
        if (
            self.width < 1
            or self.height < 1
            or not all(math.isfinite(v) for v in (self.fx, self.fy, self.cx, self.cy))
        ):
            raise ValueError(
                f"bad intrinsics: {self.width}x{self.height}, fx {self.fx}, fy {self.fy}, c ({self.cx}, {self.cy})"
            )
        if self.fx <= 0 or self.fy <= 0 or not self.depth_unit_m > 0:
            raise ValueError(
                f"fx, fy and depth_unit_m must be > 0, got {self.fx}, {self.fy}, {self.depth_unit_m}"
            )

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def load_calibration(path: str | Path) -> dict[str, CameraCalibration]:
    """Read a calibration file (see the module doc) -> ``{camera: CameraCalibration}``; clear errors."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"calibration file {path} does not exist (see docs/rgbd.md for its format)")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"calibration file {path} is not valid JSON: {e}") from e
    return parse_calibration(data, str(path))


def parse_calibration(data: Any, source: str = "the calibration") -> dict[str, CameraCalibration]:
    """``{"cameras": {name: {...}}}`` -> ``{name: CameraCalibration}``."""
    cameras = data.get("cameras") if isinstance(data, dict) else None
    if not isinstance(cameras, dict) or not cameras:
        raise ValueError(
            f'{source} must be {{"cameras": {{"<camera>": {{width, height, fx, fy, cx, cy, camera_to_base}}}}}}'
        )
    out = {}
    for name, entry in cameras.items():
        try:
            out[name] = CameraCalibration(**entry)
        except TypeError as e:
            raise ValueError(f"{source}, camera {name!r}: {e}") from e
        except ValueError as e:
            raise ValueError(f"{source}, camera {name!r}: {e}") from e
    return out


def realsense_calibration(
    serial: str | None, width: int, height: int, fps: int, camera_to_base: list[list[float]]
) -> CameraCalibration:
    """A connected RealSense's depth-stream calibration (needs ``pyrealsense2``: the ``realsense`` extra).

    Starts the depth stream at ``width`` x ``height`` @ ``fps`` (the settings you record with), reads its
    intrinsics and depth unit, and stops it. ``camera_to_base`` comes from your extrinsic calibration.
    """
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        raise ImportError("realsense_calibration needs pyrealsense2: pip install -e '.[realsense]'") from e
    config = rs.config()
    if serial:
        config.enable_device(serial)
    config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
    pipeline = rs.pipeline()
    profile = pipeline.start(config)
    try:
        intr = profile.get_stream(rs.stream.depth).as_video_stream_profile().get_intrinsics()
        unit = float(profile.get_device().first_depth_sensor().get_depth_scale())
    finally:
        pipeline.stop()
    return CameraCalibration(
        intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy, camera_to_base, unit
    )


@dataclass
class CloudSettings:
    """How depth pixels become the policy's cloud (the real-camera twin of the simulators' crop and sampling).

    Attributes:
        num_points: P, rows of the cloud.
        depth_min, depth_max: valid depth range in metres; other pixels (0 = no data) are dropped.
        crop_min, crop_max: the box in the base frame (m) that keeps the workspace (the table top and above).
        crop_rotation: 9 values, row-major: the box is tested on ``q = R p`` (identity: axis-aligned).
        use_rgb: (P, 6) xyz + rgb in [0, 1] from each camera's registered colour image.
        fps_bucket_height: ``h`` of ``fpsample.bucket_fps_kdline_sampling``.
        pixel_stride: use every k-th pixel row and column (1: every pixel). None: per camera
            ``max(1, min(H, W) // 240)``, i.e. 1 below 480 rows, 2 for a 640x480 camera. A 640x480 view of
            a table keeps ~10^5 points after the crop, and FPS over them alone takes ~14 ms on 2 CPU cores;
            at stride 2 the whole step takes ~6 ms (``benchmarks/results/depth_step.txt``).
    """

    num_points: int = 512
    depth_min: float = 0.1
    depth_max: float = 2.0
    crop_min: list[float] = field(default_factory=lambda: [-1.0, -1.0, -0.05])
    crop_max: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.0])
    crop_rotation: list[float] = field(default_factory=lambda: [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])
    use_rgb: bool = False
    fps_bucket_height: int = 5
    pixel_stride: int | None = None

    def __post_init__(self) -> None:
        if self.num_points < 1 or (self.pixel_stride is not None and self.pixel_stride < 1):
            raise ValueError(
                f"num_points and pixel_stride must be >= 1, got {self.num_points}, {self.pixel_stride}"
            )
        if not 0 <= self.depth_min < self.depth_max:
            raise ValueError(
                f"need 0 <= depth_min < depth_max (metres), got {self.depth_min}, {self.depth_max}"
            )
        if (
            len(self.crop_min) != 3
            or len(self.crop_max) != 3
            or any(a >= b for a, b in zip(self.crop_min, self.crop_max, strict=True))
        ):
            raise ValueError(f"crop_min {self.crop_min} must be below crop_max {self.crop_max} on x, y and z")
        rot = np.asarray(self.crop_rotation, dtype=np.float64)
        if rot.size != 9 or not np.allclose(rot.reshape(3, 3) @ rot.reshape(3, 3).T, np.eye(3), atol=1e-6):
            raise ValueError(
                f"crop_rotation must be 9 values of a rotation matrix, row-major, got {self.crop_rotation}"
            )

    @property
    def point_dim(self) -> int:
        return 6 if self.use_rgb else 3

    def stride(self, height: int, width: int) -> int:
        """The pixel stride for a ``height`` x ``width`` depth image (:attr:`pixel_stride`, or its auto rule)."""
        return self.pixel_stride if self.pixel_stride is not None else max(1, min(height, width) // 240)


def colors_01(rgb: np.ndarray, camera: str | None) -> np.ndarray:
    """Colours as float64 in [0, 1]: uint8 (a robot's frame) / 255, or floats already in [0, 1] (LeRobot's
    decoded images); anything else is refused rather than guessed."""
    if rgb.dtype == np.uint8:
        return rgb.astype(np.float64) / 255.0
    rgb = rgb.astype(np.float64)
    if rgb.size and (rgb.min() < 0.0 or rgb.max() > 1.0):
        raise ValueError(f"colour image {camera!r}: float colours must lie in [0, 1] (got {rgb.min():.3g}..{rgb.max():.3g}); "
                         "give uint8 (0-255) or floats in [0, 1]")  # fmt: skip
    return rgb


class DepthCloudMaker:
    """Depth images of the calibrated cameras -> one cloud (P, 3|6) float32 in the base frame.

    Args:
        calibration: ``{camera: CameraCalibration}``; every listed camera is required in each call.
        settings: range, crop and sampling.
    """

    def __init__(self, calibration: dict[str, CameraCalibration], settings: CloudSettings) -> None:
        if not calibration:
            raise ValueError("no camera to make a point cloud from: the calibration lists none")
        self.calibration = dict(
            sorted(calibration.items())
        )  # a fixed camera order: the cloud is a function of the images
        self.settings = settings
        if settings.use_rgb:
            missing = [name for name, c in self.calibration.items() if c.color is None]
            if missing:
                raise ValueError(
                    f"use_rgb needs a registered colour camera per depth camera; {missing} name none ('color')"
                )
        # Each ray component as its own contiguous array: three 1-D gathers by the valid mask are ~3x
        # faster than one (N, 3) row gather.
        self._strides = {name: settings.stride(c.height, c.width) for name, c in self.calibration.items()}
        self._rays = {name: tuple(np.ascontiguousarray(a) for a in c.intrinsics.rays().reshape(c.height, c.width, 3)
                                  [:: self._strides[name], :: self._strides[name]].reshape(-1, 3).T)
                      for name, c in self.calibration.items()}  # fmt: skip
        self._lo = np.asarray(settings.crop_min, np.float64)
        self._hi = np.asarray(settings.crop_max, np.float64)
        rot = np.asarray(settings.crop_rotation, np.float64).reshape(3, 3)
        self._crop_rot = None if np.array_equal(rot, np.eye(3)) else rot

    def camera_points(self, name: str, depth: np.ndarray, color: np.ndarray | None = None) -> np.ndarray:
        """One camera's valid, cropped points (N, 3|6) float64 in the base frame (before sampling)."""
        calib, cfg = self.calibration[name], self.settings
        depth = np.asarray(depth)
        if depth.ndim == 3 and 1 in (depth.shape[0], depth.shape[-1]):
            depth = depth.reshape(depth.shape[1:] if depth.shape[0] == 1 else depth.shape[:2])
        if depth.shape != (calib.height, calib.width):
            raise ValueError(
                f"depth image of camera {name!r} is {depth.shape[1]}x{depth.shape[0]} (WxH), its calibration "
                f"{calib.width}x{calib.height}: calibrate the camera at the resolution it records, or record at "
                "the calibrated one"
            )
        if np.issubdtype(depth.dtype, np.floating) and not np.isfinite(depth).all():
            raise ValueError(f"depth image of camera {name!r} has NaN or infinite values; give depth as the camera "
                             "reports it (0 where it has no measurement)")  # fmt: skip
        s = self._strides[name]
        z = depth[::s, ::s].reshape(-1).astype(np.float64) * calib.depth_unit_m
        valid = (z >= cfg.depth_min) & (z <= cfg.depth_max)
        if not valid.any():
            raise ValueError(
                f"camera {name!r} has no depth in [{cfg.depth_min}, {cfg.depth_max}] m (min {z.min():.3f}, max "
                f"{z.max():.3f} m): is the lens covered or the camera unplugged? Or set depth_min/depth_max, and "
                "depth_unit_m in the calibration (0.001 for millimetres)"
            )
        t = np.asarray(calib.camera_to_base, np.float64)
        rays = tuple(r[valid] for r in self._rays[name])
        pts = depth_to_points(z[valid], rays, t[:3, :3], t[:3, 3])
        keep = crop_mask(pts, self._lo, self._hi, self._crop_rot)
        pts = pts[keep]
        if cfg.use_rgb:
            if color is None:
                raise ValueError(f"use_rgb: camera {name!r} needs its colour image {calib.color!r}")
            rgb = np.asarray(color)
            if rgb.shape[:2] != (calib.height, calib.width):
                rgb = np.moveaxis(rgb, 0, -1) if rgb.shape[1:] == (calib.height, calib.width) else rgb
            if rgb.shape != (calib.height, calib.width, 3):
                raise ValueError(f"colour image {calib.color!r} of camera {name!r} must be registered to its depth "
                                 f"({calib.height}x{calib.width}x3), got {tuple(np.shape(color))}")  # fmt: skip
            rgb = rgb[::s, ::s].reshape(-1, 3)[valid][keep]
            pts = np.concatenate([pts, colors_01(rgb, calib.color)], axis=1)
        return pts

    def make(self, depths: dict[str, np.ndarray], colors: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """``{camera: depth (H, W)}`` (and ``{camera: rgb (H, W, 3)}`` with use_rgb) -> cloud (P, 3|6) float32.

        The cameras' cropped points are joined in camera-name order and reduced to P by farthest point
        sampling (repeated cyclically if fewer; P rows of zeros if the crop keeps none).
        """
        missing = [name for name in self.calibration if name not in depths]
        if missing:
            raise ValueError(f"no depth image for calibrated camera(s) {missing}; got {sorted(depths)}")
        colors = colors or {}
        parts = [self.camera_points(name, depths[name], colors.get(name)) for name in self.calibration]
        pts = np.concatenate(parts) if parts else np.zeros((0, self.settings.point_dim))
        cfg = self.settings
        if pts.shape[0] == 0:
            return np.zeros((cfg.num_points, cfg.point_dim), np.float32)
        return np.ascontiguousarray(
            pts[sample_indices(pts, cfg.num_points, cfg.fps_bucket_height)], dtype=np.float32
        )
