"""lerobot-train under ``accelerate launch``, with a probe on each rank.

    accelerate launch --cpu --num_processes=2 tests/ddp_probe.py <probe_dir> <lerobot-train args...>

Wraps lerobot-train's ``update_policy`` (one optimiser step) to record, per rank: the dataset
``index`` of every sample the rank trained on, the number of optimiser steps, and at the end the
rank's raw weights and (for policies with one) its EMA weights and EMA step count. Writes
``<probe_dir>/rank<k>.json`` and ``rank<k>.safetensors``; everything else is the stock lerobot-train.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import lerobot.scripts.lerobot_train as lerobot_train
from safetensors.torch import save_file

probe_dir, train_args = Path(sys.argv[1]), sys.argv[2:]
probe_dir.mkdir(parents=True, exist_ok=True)
state = {"indices": [], "steps": 0, "policy": None, "rank": None}
original_update_policy = lerobot_train.update_policy


def update_policy(train_metrics, policy, batch, optimizer, grad_clip_norm, accelerator, *args, **kwargs):
    state["indices"] += [int(i) for i in batch["index"].flatten().tolist()]
    out = original_update_policy(
        train_metrics, policy, batch, optimizer, grad_clip_norm, accelerator, *args, **kwargs
    )
    state["steps"] += 1
    state["policy"] = accelerator.unwrap_model(policy)
    state["rank"] = accelerator.process_index
    state["num_processes"] = accelerator.num_processes
    return out


lerobot_train.update_policy = update_policy
sys.argv = ["lerobot-train", *train_args]
lerobot_train.main()

policy, rank = state["policy"], state["rank"]
tensors = {f"raw.{k}": v.detach().cpu().contiguous() for k, v in policy.named_parameters()}
ema = getattr(policy, "_ema", None)
if ema is not None:
    ema.apply(False)  # the raw weights in the module (a save swaps the EMA in and out)
    tensors = {f"raw.{k}": v.detach().cpu().contiguous() for k, v in policy.named_parameters()}
    tensors |= {f"ema.{k}": v.detach().cpu().contiguous() for k, v in ema.ema_state_dict().items()}
save_file(tensors, str(probe_dir / f"rank{rank}.safetensors"))
(probe_dir / f"rank{rank}.json").write_text(json.dumps({
    "rank": rank,
    "num_processes": state["num_processes"],
    "steps": state["steps"],
    "indices": state["indices"],
    "ema_steps": None if ema is None else ema.step_count,
}))  # fmt: skip
