"""Configuration of X-DP3: DP3 plus the X-Imitator pose branch, as the LeRobot policy type `x_dp3`."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import PolicyFeature

from lerobot_ximitator.core.interaction import ChunkWindow, InteractionConfig
from lerobot_ximitator.features import OBJECT_POSE
from lerobot_ximitator.policies.dp3.configuration_dp3 import DP3Config
from lerobot_ximitator.pose import num_objects

MISSING_POSE_HELP = (
    "X-Imitator policies learn from the target objects' poses: the training dataset must have the feature "
    f"'{OBJECT_POSE}' (float32, 9 values per object: [tx, ty, tz, R00, R10, R20, R01, R11, R21], world frame). "
    "Record MetaWorld demos that carry it with `lerobot-ximitator-record`, or add it to an existing dataset with "
    "lerobot_ximitator.data.object_pose.add_object_pose (see docs/datasets.md). Use --policy.type=dp3 to train without poses."
)


@PreTrainedConfig.register_subclass("x_dp3")
@dataclass
class XDP3Config(DP3Config):
    """X-DP3 (paper section 3.3): DP3's action head conditioned on F_vis + phi_a(P_prev), and a pose
    head conditioned on F_vis + phi_p(A_prev), with phi a 3-layer MLP on each flattened past chunk.

    All DP3 options apply. The interaction options are under ``interaction`` (e.g.
    ``--policy.interaction.n_cond_steps=8``, ``--policy.interaction.pose_loss_weight=1.0``).

    Args:
        interaction: N, lambda, condition noise, phi and the pose head; see :class:`InteractionConfig`.
        pose_feature: the ``observation.object_pose`` feature (shape (9n,)), read from the dataset.
            It is a training target, not a policy input: it is moved out of ``input_features``, so the
            policy never asks the env for it.
    """

    interaction: InteractionConfig = field(default_factory=InteractionConfig)
    pose_feature: PolicyFeature | None = None

    def __post_init__(self):
        super().__post_init__()
        self.interaction.validate(self.horizon)

    @property
    def window(self) -> ChunkWindow:
        return ChunkWindow(self.interaction.n_cond_steps, 1 - self.n_obs_steps, self.horizon)

    @property
    def action_delta_indices(self) -> list[int]:
        return self.window.indices

    @property
    def delta_indices_overrides(self) -> dict[str, list[int]]:
        """Per-key windows that LeRobot's resolve_delta_timestamps cannot express (see data/windows.py)."""
        return {OBJECT_POSE: self.window.indices}

    def validate_features(self) -> None:
        if self.input_features and OBJECT_POSE in self.input_features:
            self.pose_feature = self.input_features.pop(OBJECT_POSE)
        if self.pose_feature is None:
            raise ValueError(f"{self.type}: no '{OBJECT_POSE}' feature. {MISSING_POSE_HELP}")
        shape = tuple(self.pose_feature.shape)
        if len(shape) != 1:
            raise ValueError(f"'{OBJECT_POSE}' must be a flat vector of length 9*n, got shape {shape}")
        num_objects(shape[0])
        super().validate_features()

    @property
    def pose_dim(self) -> int:
        return self.pose_feature.shape[0]
