"""Configuration of X-ACT: LeRobot's ACT plus the X-Imitator pose branch, as the LeRobot policy type `x_act`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig

from lerobot_ximitator.core.interaction import InteractionConfig
from lerobot_ximitator.core.x_policy import InteractionConfigMixin
from lerobot_ximitator.policies.presets import apply_preset

CPU_PRESET: dict[str, Any] = {
    "dim_model": 256,
    "dim_feedforward": 1024,
    "n_encoder_layers": 2,
    "n_vae_encoder_layers": 2,
}
"""``--policy.preset=cpu``: "a smaller model for ACT" (as the paper trains it) that fits 2 CPU cores.

Fills these fields where they are left at LeRobot's defaults (a value given on the command line is
kept). Use it with 128x128 (or smaller) images; benchmarks/results/x_act_vs_act.txt has its cost."""

PRESETS: dict[str, dict[str, Any]] = {"cpu": CPU_PRESET}


@PreTrainedConfig.register_subclass("x_act")
@dataclass
class XACTConfig(InteractionConfigMixin, ACTConfig):
    """X-ACT (paper section 3.3): ACT whose transformer also reads N pose tokens, and a pose head.

    Each past chunk (actions, poses: (N, D)) becomes N tokens of ``dim_model`` (a linear map per step
    plus a learned step embedding), refined by self-attention, then by cross-attention to ACT's
    visual tokens (all cameras, with their 2-D sine positions): F_pose and F_act. The N F_pose tokens
    join ACT's encoder input between the 1-D tokens (latent, state) and the image tokens; the pose
    head (the shared lightweight diffusion head, over the same H steps) is conditioned on
    mean(F_vis) + mean(F_act). A chunk or a training sample without a full past runs ACT exactly as
    it is, without the tokens.

    Every ACT option applies (``--policy.dim_model``, ``--policy.kl_weight``, ...), with the
    paper's chunking: ``chunk_size`` H = 48, ``n_action_steps`` K = 8 (any 1 <= K <= H works: the
    history of executed steps is rolling). LeRobot's default ``pretrained_backbone_weights``
    (ImageNet ResNet18) is kept; on a machine without internet pass
    ``--policy.pretrained_backbone_weights=null``.

    Args:
        interaction: N, lambda, condition noise, the condition-token layers and the pose head; see
            :class:`~lerobot_ximitator.core.interaction.InteractionConfig` (``fusion`` is "concat";
            the shared pose head, one DDIM step from t = T-1).
        pose_feature: the ``observation.object_pose`` training target (shape (9n,)), moved out of
            ``input_features`` so that the policy never asks the env for it.
        preset: None, or "cpu" (:data:`CPU_PRESET`).
        cache_decoded_frames: decode each training video once and serve frames from memory
            (for small datasets; see docs/datasets.md "Decoded-frame cache").
        observation_settings: how the training data's observations were made (cameras, image size...),
            from the dataset's sidecar (``meta/ximitator.json``); an env that announces others is refused at
            evaluation. None: unknown.
        check_observation_settings: refuse such an env (set False to evaluate anyway, knowingly).
        dataset_env_type: the ``--env.type`` the training recording came from (its ``meta/info.json``), named
            when the checkpoint is evaluated in an env it does not fit. None: unknown.
    """

    chunk_size: int = 48
    n_action_steps: int = 8
    interaction: InteractionConfig = field(default_factory=InteractionConfig)
    pose_feature: PolicyFeature | None = None
    preset: str | None = None
    cache_decoded_frames: bool = False
    observation_settings: dict[str, Any] | None = None
    check_observation_settings: bool = True
    dataset_env_type: str | None = None

    supported_fusions: ClassVar[tuple[str, ...]] = ("concat",)
    diffusion_action_head: ClassVar[bool] = False  # ACT's action head is an L1 regression

    def __post_init__(self):
        if self.temporal_ensemble_coeff is not None:
            raise ValueError(
                "x_act does not support temporal_ensemble_coeff: temporal ensembling re-plans at every step and "
                "blends overlapping chunks, so there is no single executed chunk to condition the next one on. "
                "Leave --policy.temporal_ensemble_coeff unset (x_act executes n_action_steps of each chunk)."
            )
        apply_preset(self, PRESETS, self.preset)
        if not isinstance(self.n_action_steps, int) or not 1 <= self.n_action_steps <= self.chunk_size:
            raise ValueError(
                f"n_action_steps (K) must be an integer in [1, chunk_size={self.chunk_size}], got "
                f"{self.n_action_steps!r}"
            )
        super().__post_init__()
        self.validate_interaction()

    @property
    def horizon(self) -> int:
        """H: ACT's ``chunk_size``, the length of the action and pose chunks (from the current frame on)."""
        return self.chunk_size

    def validate_features(self) -> None:
        super().validate_features()  # takes the pose target out, then ACT's checks
        if not self.image_features:
            raise ValueError(
                "x_act needs at least one camera input ('observation.image' or 'observation.images.<name>'): "
                "its condition tokens cross-attend to ACT's visual tokens. Record with image_mode=video or image."
            )
        shapes = {key: tuple(ft.shape) for key, ft in self.image_features.items()}
        if len(set(shapes.values())) > 1:
            raise ValueError(f"x_act (like ACT) needs every camera at the same image size, got {shapes}")
