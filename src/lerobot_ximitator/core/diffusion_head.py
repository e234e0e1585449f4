"""A conditional diffusion head over a chunk: LeRobot's 1-d UNet plus a diffusers scheduler.

One component, one job: given a global condition vector, learn to denoise (B, T, D) chunks, and
sample them. DP3's action head and every X- policy's lightweight pose head are instances of it,
with their own sizes and scheduler settings.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import torch
import torch.nn.functional as F  # noqa: N812
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.diffusion.modeling_diffusion import DiffusionConditionalUnet1d, _make_noise_scheduler
from torch import Tensor, nn


@dataclass
class DiffusionHeadConfig:
    """Size and noise schedule of one diffusion head.

    Args:
        down_dims: channels of each UNet stage; the chunk length must be divisible by
            ``2 ** (len(down_dims) - 1)``. DP3 "simple" = (128, 256, 384), DP3 full = (256, 512, 1024).
        kernel_size: temporal kernel size of the UNet convolutions.
        n_groups: GroupNorm groups in the UNet blocks (must divide every entry of down_dims).
        diffusion_step_embed_dim: size of the diffusion-timestep embedding.
        use_film_scale_modulation: FiLM with scale and bias (True, as DP3) or bias only.
        noise_scheduler_type: "DDIM" or "DDPM" (diffusers).
        num_train_timesteps: diffusion steps in training.
        num_inference_steps: denoising steps at inference (None = num_train_timesteps).
        timestep_spacing: which training timesteps those steps visit (diffusers' option).
            "leading" (diffusers' default): 0, T/n, 2T/n, ... so the first step sees pure noise at
            t = (n-1)T/n, not at T-1 (at n = 1, t = 0: useless). "trailing": T-1, T-1-T/n, ..., so
            the first step always starts from pure noise at the last training timestep, as trained;
            the right choice for few steps.
        beta_schedule, beta_start, beta_end: diffusers beta schedule.
        prediction_type: "sample" (predict the clean chunk, DP3's default) or "epsilon".
        clip_sample, clip_sample_range: clip the denoised sample (data is normalised to [-1, 1]).
    """

    down_dims: tuple[int, ...] = (128, 256, 384)
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128
    use_film_scale_modulation: bool = True
    noise_scheduler_type: str = "DDIM"
    num_train_timesteps: int = 100
    num_inference_steps: int | None = 10
    timestep_spacing: str = "leading"
    beta_schedule: str = "squaredcos_cap_v2"
    beta_start: float = 0.0001
    beta_end: float = 0.02
    prediction_type: str = "sample"
    clip_sample: bool = True
    clip_sample_range: float = 1.0

    def validate(self, chunk_length: int, name: str) -> None:
        """Raise a ValueError that names ``name`` (e.g. "action_head") if this head cannot work."""
        if self.prediction_type not in ("sample", "epsilon"):
            raise ValueError(
                f"{name}.prediction_type must be 'sample' or 'epsilon', got {self.prediction_type!r}"
            )
        if self.noise_scheduler_type not in ("DDIM", "DDPM"):
            raise ValueError(
                f"{name}.noise_scheduler_type must be 'DDIM' or 'DDPM', got {self.noise_scheduler_type!r}"
            )
        if self.timestep_spacing not in ("leading", "trailing", "linspace"):
            raise ValueError(
                f"{name}.timestep_spacing must be 'leading', 'trailing' or 'linspace', got {self.timestep_spacing!r}"
            )
        if not self.down_dims:
            raise ValueError(f"{name}.down_dims must not be empty")
        factor = 2 ** (len(self.down_dims) - 1)
        if chunk_length % factor != 0:
            raise ValueError(
                f"{name}: chunk length {chunk_length} must be divisible by 2**(len(down_dims)-1) = {factor} "
                f"(down_dims={self.down_dims}); change the horizon or the number of UNet stages"
            )
        if any(d % self.n_groups for d in self.down_dims):
            raise ValueError(
                f"{name}.n_groups={self.n_groups} must divide every entry of down_dims={self.down_dims}"
            )
        if (
            self.num_inference_steps is not None
            and not 1 <= self.num_inference_steps <= self.num_train_timesteps
        ):
            raise ValueError(
                f"{name}.num_inference_steps must be in [1, num_train_timesteps={self.num_train_timesteps}], "
                f"got {self.num_inference_steps}"
            )


@dataclass
class PoseHeadConfig(DiffusionHeadConfig):
    """The lightweight pose head: a 2-stage UNet, about 1/5 of DP3-simple's action UNet, sampled in
    ONE DDIM step from pure noise at the last training timestep ("trailing" spacing).

    The head predicts the clean chunk ("sample"), so that one step is its x0 prediction, a case it is
    trained on. On two checkpoints (x_dp3 and x_act, door-open-v3) one step gave the same pose error
    and success as 10 leading steps (benchmarks/results/pose_head_steps.txt), at a tenth of the cost
    (x_dp3's pose branch at 10 steps is a quarter of DP3's whole chunk, and slows the episode loop on
    2 cores even off the critical path: benchmarks/results/x_dp3_vs_dp3.txt).
    ``--policy.interaction.pose_head.num_inference_steps`` / ``.timestep_spacing`` change it, also at
    evaluation time.

    A class of its own (not a ``DiffusionHeadConfig`` made by a factory) because draccus builds a
    nested config from the class defaults as soon as one of its fields is given on the command line:
    ``--policy.interaction.pose_head.down_dims=[64,128]`` must keep these defaults.
    """

    down_dims: tuple[int, ...] = (64, 128)
    diffusion_step_embed_dim: int = 64
    num_inference_steps: int | None = 1
    timestep_spacing: str = "trailing"


class DiffusionChunkHead(nn.Module):
    """Denoises (B, T, dim) chunks conditioned on a (B, cond_dim) vector.

    Args:
        dim: size of one chunk step (action dim, or 9n for poses).
        chunk_length: T.
        cond_dim: size of the global condition.
        config: the head's size and scheduler.
    """

    def __init__(self, dim: int, chunk_length: int, cond_dim: int, config: DiffusionHeadConfig):
        super().__init__()
        self.dim = dim
        self.chunk_length = chunk_length
        self.config = config
        # LeRobot's UNet reads its sizes from a DiffusionConfig; give it exactly the fields it reads.
        unet_cfg = SimpleNamespace(
            action_feature=PolicyFeature(type=FeatureType.ACTION, shape=(dim,)),
            down_dims=tuple(config.down_dims),
            kernel_size=config.kernel_size,
            n_groups=config.n_groups,
            diffusion_step_embed_dim=config.diffusion_step_embed_dim,
            use_film_scale_modulation=config.use_film_scale_modulation,
            gradient_checkpointing=False,
        )
        self.unet = DiffusionConditionalUnet1d(unet_cfg, global_cond_dim=cond_dim)
        self.scheduler = _make_noise_scheduler(
            config.noise_scheduler_type,
            num_train_timesteps=config.num_train_timesteps,
            beta_start=config.beta_start,
            beta_end=config.beta_end,
            beta_schedule=config.beta_schedule,
            clip_sample=config.clip_sample,
            clip_sample_range=config.clip_sample_range,
            prediction_type=config.prediction_type,
            timestep_spacing=config.timestep_spacing,
        )
        self.num_inference_steps = config.num_inference_steps or config.num_train_timesteps

    def loss(
        self,
        target: Tensor,
        cond: Tensor,
        valid: Tensor | None = None,
        per_dim: bool = False,
        noise: Tensor | None = None,
        timesteps: Tensor | None = None,
    ) -> Tensor:
        """Denoising MSE.

        Args:
            target: (B, T, dim) clean chunks.
            cond: (B, cond_dim).
            valid: optional (B, T) bool, False for steps to leave out of the loss (padding).
            per_dim: return the loss of each dimension (B, dim) instead of their mean.
            noise: optional (B, T, dim) noise to add (default: drawn); with ``timesteps``, the loss of two
                checkpoints on the same draws (the diagnostics' probes).
            timesteps: optional (B,) long training timesteps (default: drawn uniformly).
        Returns:
            (B,) per-sample loss (mean over valid steps and dims), or (B, dim) with ``per_dim``.
        """
        if noise is None:
            noise = torch.randn_like(target)
        t = timesteps
        if t is None:
            t = torch.randint(
                0, self.scheduler.config.num_train_timesteps, (target.shape[0],), device=target.device
            )
        noisy = self.scheduler.add_noise(target, noise, t)
        pred = self.unet(noisy, t, global_cond=cond)
        goal = target if self.config.prediction_type == "sample" else noise
        err = F.mse_loss(pred, goal, reduction="none")  # (B, T, dim)
        if per_dim:
            if valid is None:
                return err.mean(dim=1)
            mask = valid.unsqueeze(-1).to(err.dtype)
            return (err * mask).sum(dim=1) / mask.sum(dim=1).clamp_min(1)
        if valid is None:
            return err.mean(dim=(1, 2))
        mask = valid.unsqueeze(-1).to(err.dtype)
        return (err * mask).sum(dim=(1, 2)) / (mask.sum(dim=(1, 2)) * err.shape[-1]).clamp_min(1)

    @torch.no_grad()
    def sample(
        self, cond: Tensor, generator: torch.Generator | None = None, noise: Tensor | None = None
    ) -> Tensor:
        """Run the reverse diffusion.

        Args:
            cond: (B, cond_dim).
            generator: optional torch generator for the initial noise and stochastic schedulers.
            noise: optional (B, T, dim) initial noise (overrides the generator).
        Returns:
            (B, T, dim) denoised chunks.
        """
        sample = noise
        if sample is None:
            sample = torch.randn(
                (cond.shape[0], self.chunk_length, self.dim),
                generator=generator,
                device=cond.device,
                dtype=cond.dtype,
            )
        self.scheduler.set_timesteps(self.num_inference_steps)
        for t in self.scheduler.timesteps:
            ts = torch.full((cond.shape[0],), int(t), dtype=torch.long, device=cond.device)
            out = self.unet(sample, ts, global_cond=cond)
            sample = self.scheduler.step(out, t, sample, generator=generator).prev_sample
        return sample
