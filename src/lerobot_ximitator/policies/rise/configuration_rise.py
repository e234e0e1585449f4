"""Configuration of RISE (Wang et al. 2024, "RISE: 3D Perception Makes Real-World Robot Imitation Simple
and Effective"), as a LeRobot policy type `rise`."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode

from lerobot_ximitator.core.diffusion_head import DiffusionHeadConfig
from lerobot_ximitator.encoders.sparse import CPU_PLANES, PAPER_PLANES
from lerobot_ximitator.policies.point_cloud_diffusion import PointCloudDiffusionConfig
from lerobot_ximitator.policies.presets import apply_preset


@dataclass
class RISEActionHeadConfig(DiffusionHeadConfig):
    """RISE's action head: a conditional 1-d UNet (256, 512), step embedding 256, FiLM scale and bias;
    DDIM with 100 training and 20 inference steps, epsilon prediction, squared-cosine betas, clipped
    samples (the authors' code; diffusers' default "leading" timestep spacing).

    A class of its own so that ``--policy.action_head.<field>`` keeps these defaults (draccus builds
    a nested config from its class defaults).
    """

    down_dims: tuple[int, ...] = (256, 512)
    diffusion_step_embed_dim: int = 256
    num_inference_steps: int | None = 20
    prediction_type: str = "epsilon"


CPU_PRESET: dict[str, Any] = {
    "encoder_widths": CPU_PLANES,
    "dim_model": 256,
    "dim_feedforward": 1024,
    "n_encoder_layers": 2,
    "action_head.down_dims": (128, 256),
    "action_head.diffusion_step_embed_dim": 128,
}
"""``--policy.preset=cpu``: encoder widths halved (32..256), d 256, FFN 1024, 2 encoder layers, UNet
(128, 256). Fills these fields where they are left at their defaults (a value given on the command line
is kept). Its cost on 2 CPU cores is in benchmarks/results/x_rise_vs_rise.txt."""

PRESETS: dict[str, dict[str, Any]] = {"cpu": CPU_PRESET}


@PreTrainedConfig.register_subclass("rise")
@dataclass
class RISEConfig(PointCloudDiffusionConfig):
    """RISE: a sparse 3-D convolutional encoder, a transformer, and a diffusion action head.

        point cloud (B, P, C), metres --voxels (5 mm)--> sparse ResNet14 --> <= 100 tokens (B, T, d)
        tokens + sine positions --transformer encoder--> memory --decoder, 1 learned query--> readout (B, d)
        readout --FiLM--> conditional 1-d UNet --DDIM--> actions (B, H, action_dim)

    Input: ``observation.point_cloud`` (P, 3) xyz or (P, 6) xyz + rgb, world frame, one frame per
    sample; RISE reads no robot state (an ``observation.state`` feature is ignored). The cloud is
    voxelised inside the policy, in metres, so it is never normalised (``STATE: IDENTITY``; RISE
    reads no other state-type feature), and training and evaluation voxelise alike.
    Defaults are the paper's sizes and the authors' X-RISE recipe (H 16, K 8, AdamW 1e-4 with 2000
    warm-up steps, no EMA, no gradient clipping; batch 128 in their runs); ``--policy.preset=cpu``
    is a smaller model for CPU training.

    Args:
        n_obs_steps: 1 (RISE encodes the current cloud only).
        use_point_color: voxel features xyz + rgb (RISE) instead of xyz (X-RISE) on a (P, 6) cloud.
        voxel_size: voxel edge in metres.
        encoder_widths: the sparse ResNet's stage widths, one BasicBlock each: (64, 128, 256, 512) is
            RISE's ResNet14 (tokens at stride 32); fewer stages give a finer token stride 2**(1 + stages).
        max_tokens: tokens per cloud (stride-32 voxels); a cloud with more is truncated
            deterministically (a logged warning).
        token_truncation: which tokens a truncated cloud keeps: "even" (evenly spaced in voxel order,
            over the whole cloud) or "first" (the first ones in voxel order, like RISE's first 100 in
            MinkowskiEngine's hash order).
        voxel_reduce: features of a voxel: the "mean" of its points or the "first" one.
        dim_model, n_heads, n_encoder_layers, n_decoder_layers, dim_feedforward, dropout: the DETR-style
            transformer (post-norm, positions added to queries and keys).
        action_head: see :class:`RISEActionHeadConfig`.
        preset: None (the paper's sizes), or "cpu" (:data:`CPU_PRESET`).
    """

    n_obs_steps: int = 1
    horizon: int = 16
    n_action_steps: int = 8

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.MIN_MAX,
        }
    )

    voxel_size: float = 0.005
    encoder_widths: tuple[int, ...] = PAPER_PLANES
    max_tokens: int = 100
    token_truncation: str = "even"
    voxel_reduce: str = "mean"

    dim_model: int = 512
    n_heads: int = 8
    n_encoder_layers: int = 4
    n_decoder_layers: int = 1
    dim_feedforward: int = 2048
    dropout: float = 0.1

    action_head: RISEActionHeadConfig = field(default_factory=RISEActionHeadConfig)

    use_ema: bool = False
    optimizer_grad_clip_norm: float = 0.0
    scheduler_warmup_steps: int = 2000

    preset: str | None = None

    def __post_init__(self):
        apply_preset(self, PRESETS, self.preset)
        super().__post_init__()
        if self.n_obs_steps != 1:
            raise ValueError(
                f"{self.type} encodes one point cloud per sample: n_obs_steps must be 1, got {self.n_obs_steps}"
            )
        if self.voxel_size <= 0:
            raise ValueError(f"voxel_size must be > 0 metres, got {self.voxel_size}")
        if self.max_tokens < 1:
            raise ValueError(f"max_tokens must be >= 1, got {self.max_tokens}")
        if self.token_truncation not in ("even", "first"):
            raise ValueError(f"token_truncation must be 'even' or 'first', got {self.token_truncation!r}")
        if self.voxel_reduce not in ("mean", "first"):
            raise ValueError(f"voxel_reduce must be 'mean' or 'first', got {self.voxel_reduce!r}")
        if len(self.encoder_widths) < 1:
            raise ValueError("encoder_widths must name at least one stage")
        if self.dim_model % self.n_heads:
            raise ValueError(f"dim_model={self.dim_model} must be divisible by n_heads={self.n_heads}")
        if self.n_encoder_layers < 1 or self.n_decoder_layers < 1:
            raise ValueError("n_encoder_layers and n_decoder_layers must be >= 1")
