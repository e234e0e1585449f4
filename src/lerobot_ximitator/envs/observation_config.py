"""Settings of the shared MetaWorld observation builder (light: no mujoco import).

The same :class:`ObservationConfig` is a field of the recorder's config (``--obs.*``) and of the
``x_metaworld`` EnvConfig (``--env.obs.*``): record and evaluate with the same values, or the policy
sees something at test time that it never saw in training. The recorder writes the values it used to
``<root>/meta/x_metaworld_observation.json``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Literal

StateType = Literal["tcp_fingers", "hand_gripper"]

STATE_DIMS: dict[str, int] = {"tcp_fingers": 9, "hand_gripper": 4}
STATE_NAMES: dict[str, list[str]] = {
    "tcp_fingers": [
        "tcp.x", "tcp.y", "tcp.z",
        "right_finger.x", "right_finger.y", "right_finger.z",
        "left_finger.x", "left_finger.y", "left_finger.z",
    ],
    "hand_gripper": ["hand.x", "hand.y", "hand.z", "gripper_opening"],
}  # fmt: skip


@dataclass
class ObservationConfig:
    """What one observation contains and how it is computed.

    Attributes:
        image_height, image_width: size of the RGB image and of the depth image the points come from.
        camera_name: MuJoCo camera. ``corner2`` images come out rotated by 180 degrees and are flipped
            back (both axes) before they are returned as ``pixels``.
        camera_pos: world position (m) written to ``model.cam_pos`` of that camera before rendering, or
            None to keep the model's. The default is the close-up corner2 placement LeRobot's metaworld
            env and DP3 use (the model's own corner2 sits at (1.3, -0.2, 1.1) and sees mostly floor).
        num_points: P, rows of ``point_cloud`` after cropping and farthest point sampling.
        use_rgb: if True ``point_cloud`` is (P, 6) = xyz + rgb in [0, 1], else (P, 3) xyz.
        crop_min, crop_max: axis-aligned workspace box in the world frame (m); points outside are dropped.
            The default keeps the table top (z = 0) inside the retaining walls and everything up to
            0.6 m above it, and drops the floor, table sides, walls and background.
        fps_bucket_height: ``h`` of ``fpsample.bucket_fps_kdline_sampling`` (bucket size 2**h).
        state: ``agent_pos`` definition: ``tcp_fingers`` (9: tool-centre point, right finger, left
            finger positions; DP3-style) or ``hand_gripper`` (4: hand xyz + gripper opening in [0, 1],
            i.e. MetaWorld's ``obs[:4]`` as LeRobot's metaworld env uses).
    """

    image_height: int = 128
    image_width: int = 128
    camera_name: str = "corner2"
    camera_pos: list[float] | None = field(default_factory=lambda: [0.75, 0.075, 0.7])
    num_points: int = 512
    use_rgb: bool = False
    crop_min: list[float] = field(default_factory=lambda: [-0.55, 0.25, -0.01])
    crop_max: list[float] = field(default_factory=lambda: [0.55, 1.05, 0.6])
    fps_bucket_height: int = 5
    state: str = "tcp_fingers"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError on inconsistent settings."""
        if self.image_height < 8 or self.image_width < 8:
            raise ValueError(f"image size must be >= 8x8, got {self.image_height}x{self.image_width}")
        if self.num_points < 1:
            raise ValueError(f"num_points must be >= 1, got {self.num_points}")
        if self.state not in STATE_DIMS:
            raise ValueError(f"state must be one of {sorted(STATE_DIMS)}, got {self.state!r}")
        if len(self.crop_min) != 3 or len(self.crop_max) != 3:
            raise ValueError("crop_min and crop_max must have 3 values (x, y, z in metres)")
        if any(lo >= hi for lo, hi in zip(self.crop_min, self.crop_max, strict=True)):
            raise ValueError(f"crop_min {self.crop_min} must be below crop_max {self.crop_max} on every axis")
        if self.camera_pos is not None and len(self.camera_pos) != 3:
            raise ValueError(f"camera_pos must have 3 values or be None, got {self.camera_pos}")
        if not 1 <= self.fps_bucket_height <= 16:
            raise ValueError(f"fps_bucket_height must be in [1, 16], got {self.fps_bucket_height}")

    @property
    def point_dim(self) -> int:
        """Columns of ``point_cloud``: 6 with rgb, else 3."""
        return 6 if self.use_rgb else 3

    @property
    def state_dim(self) -> int:
        """Length D of ``agent_pos``."""
        return STATE_DIMS[self.state]

    @property
    def state_names(self) -> list[str]:
        """Names of the ``agent_pos`` dimensions (dataset feature metadata)."""
        return list(STATE_NAMES[self.state])

    @property
    def point_names(self) -> list[str]:
        """Names of the two ``point_cloud`` axes (dataset feature metadata)."""
        return ["point", "xyzrgb" if self.use_rgb else "xyz"]

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable copy of the settings."""
        return asdict(self)
