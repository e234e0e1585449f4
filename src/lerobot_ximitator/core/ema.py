"""Exponential moving average of a policy's weights: evaluated and saved, and resumable.

DP3 (and RISE) evaluate the EMA of the weights, not the raw ones. :class:`ParameterEMA` wraps
diffusers' ``EMAModel`` with the three things a LeRobot policy needs around it:

* swapping the EMA weights in for evaluation and the raw ones back for training;
* the EMA weights as a named state dict, for ``model.safetensors`` (what evaluation and the Hub load);
* a resumable training state: raw weights, EMA shadow and EMA step, written next to LeRobot's own
  ``training_state/`` of a lerobot-train checkpoint and read back when lerobot-train resumes.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
from lerobot.configs import parser
from lerobot.utils.constants import PRETRAINED_MODEL_DIR, TRAINING_STATE_DIR
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

EMA_STATE_FILE = "ema_state.safetensors"
"""File in a checkpoint's ``training_state/`` holding ``raw.<param>``, ``ema.<param>`` and ``ema_step``."""


def training_state_file(pretrained_dir: str | Path) -> Path | None:
    """``<checkpoint>/training_state/ema_state.safetensors`` for a lerobot-train ``pretrained_model`` dir.

    None when ``pretrained_dir`` is not laid out as a lerobot-train checkpoint (a Hub download, a
    folder saved by hand): there is no training state to write or read there.
    """
    path = Path(pretrained_dir)
    if path.name != PRETRAINED_MODEL_DIR:
        return None
    return path.parent / TRAINING_STATE_DIR / EMA_STATE_FILE


def lerobot_train_is_resuming(argv: list[str] | None = None) -> bool:
    """True when this process is ``lerobot-train --resume=true``.

    LeRobot's resume is a command-line feature (its TrainPipelineConfig reads ``--config_path`` from
    ``sys.argv`` the same way), and nothing it passes to a policy tells a resume from a fine-tuning
    run (``--policy.path``), which must start a fresh EMA from the checkpoint's EMA weights.
    """
    value = parser.parse_arg("resume", sys.argv[1:] if argv is None else argv)
    return value is not None and value.strip().lower() in ("true", "1", "yes")


class ParameterEMA:
    """EMA of ``module``'s parameters with warm-up ``decay = min(max_decay, 1 - (1 + step) ** -power)``.

    Args:
        module: the policy; its parameters are averaged in ``named_parameters()`` order.
        max_decay, power: the warm-up schedule (DP3: 0.9999, 0.75).
    """

    def __init__(self, module: nn.Module, max_decay: float, power: float):
        from diffusers.training_utils import EMAModel

        self.module = module
        # foreach: one kernel per op over all tensors instead of a Python loop over them, 0.78-0.86x the
        # time (benchmarks/results/train_step.txt). The averages agree to float32 rounding, not bit for bit,
        # once the weights move between updates (the train_step check held the weights still; x_dp3
        # trained 30 steps at a commit before the switch and one after: weights at most 6e-8 apart,
        # benchmarks/probes/same_recipe_across_commits.txt)
        self.ema = EMAModel(
            module.parameters(),
            decay=max_decay,
            use_ema_warmup=True,
            inv_gamma=1.0,
            power=power,
            foreach=True,
        )
        self.applied = False  # True while the module holds the EMA weights

    @property
    def step_count(self) -> int:
        return int(self.ema.optimization_step)

    def _params(self) -> list[nn.Parameter]:
        """The module's parameters, with the EMA tensors moved to their device if they are elsewhere
        (a state restored on the CPU, a policy moved after the EMA was made)."""
        params = list(self.module.parameters())
        if self.ema.shadow_params and self.ema.shadow_params[0].device != params[0].device:
            self.ema.to(device=params[0].device)
        return params

    def step(self) -> None:
        """Advance the average with the module's current (raw) weights; call after each optimiser step."""
        if self.applied:
            raise RuntimeError("EMA step while the EMA weights are swapped in: call policy.train() first")
        self.ema.step(self._params())

    def apply(self, on: bool) -> None:
        """Swap the EMA weights into the module (on) or the raw weights back (off). Idempotent."""
        if on == self.applied:
            return
        params = self._params()
        if on:
            self.ema.store(params)
            self.ema.copy_to(params)
        else:
            self.ema.restore(params)
        self.applied = on

    def ema_state_dict(self) -> dict[str, Tensor]:
        """``{param name: EMA tensor}``, the module's parameter names."""
        names = [name for name, _ in self.module.named_parameters()]
        return dict(zip(names, self.ema.shadow_params, strict=True))

    def raw_state_dict(self) -> dict[str, Tensor]:
        """``{param name: raw (trained) tensor}``, whichever weights the module holds right now."""
        names = [name for name, _ in self.module.named_parameters()]
        if self.applied:
            return dict(zip(names, self.ema.temp_stored_params, strict=True))
        return {name: p.detach() for name, p in self.module.named_parameters()}

    def save_training_state(self, path: Path, raw: dict[str, Tensor] | None = None) -> None:
        """Write raw weights (``raw`` if given, e.g. a gathered FSDP state dict), EMA weights and step."""
        raw = self.raw_state_dict() if raw is None else raw
        tensors = {f"raw.{k}": v.detach().cpu().contiguous() for k, v in raw.items()}
        tensors |= {f"ema.{k}": v.detach().cpu().contiguous() for k, v in self.ema_state_dict().items()}
        tensors["ema_step"] = torch.tensor(self.step_count, dtype=torch.int64)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        save_file(tensors, str(tmp))
        tmp.replace(path)  # never leave a half-written file where a resume would read it

    @classmethod
    def resume(cls, module: nn.Module, path: Path, max_decay: float, power: float) -> ParameterEMA:
        """Restore a :meth:`save_training_state` file: the module gets the raw weights, the EMA its state.

        Raises ValueError naming the parameters when the file does not match the module.
        """
        tensors = load_file(str(path))
        names = [name for name, _ in module.named_parameters()]
        missing = [n for n in names if f"raw.{n}" not in tensors or f"ema.{n}" not in tensors]
        if missing or "ema_step" not in tensors:
            raise ValueError(
                f"{path} does not match this policy (missing {missing[:5]}{'...' if len(missing) > 5 else ''}"
                f"{' and ema_step' if 'ema_step' not in tensors else ''}); resume from a checkpoint of the same run"
            )
        with torch.no_grad():
            for name, param in module.named_parameters():
                param.copy_(tensors[f"raw.{name}"].to(param))
        out = cls(module, max_decay, power)
        params = dict(module.named_parameters())
        out.ema.shadow_params = [tensors[f"ema.{n}"].to(params[n]) for n in names]
        out.ema.optimization_step = int(tensors["ema_step"])
        return out
