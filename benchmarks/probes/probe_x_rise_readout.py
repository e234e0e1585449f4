"""What x_rise's action head is given: the decoder readout for RISE's learned query against phi(past poses).

RISE's decoder reads the encoder memory out with one query over a zero target, so in its first layer the
query only sets the cross-attention weights, and the readout is a weighted mean of memory tokens. X-RISE
(``readout_query=replace``) swaps the learned query for phi_a(past poses): the past poses can reach the
action head only through which tokens that mean weights. This probe measures, on training frames of a
checkpoint's own dataset (frames with a full past, ground-truth past poses, no condition noise):

- the query norms (learned, and the query each checkpoint's ``readout_query`` makes from phi(past));
- the first decoder layer's cross-attention: entropy as a fraction of log(tokens) (1 = uniform), and
  the effective number of tokens exp(entropy) against the number of tokens;
- how much the action condition moves with the past: the distance between a row's readout for its own
  past and for another row's past (same observation), against the distance between two rows' readouts
  (different observations, each its own past). Near 0: the past poses barely reach the action head.
- the same for the executed actions themselves (``action_shift_*``): the action head sampled from each
  condition with one fixed initial noise per row (DDIM, deterministic), the RMS difference over the K
  executed steps of the chunk and the action dims, in normalised action units. The readout's distance
  says how far the condition moves; this says how far the arm would.

Usage (from the repository root; each argument a checkpoint's pretrained_model directory, whose
train_config.json names its dataset):

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/probes/probe_x_rise_readout.py \\
        <run>/cells/door-open-v3/x_rise/seed1/train/checkpoints/last/pretrained_model ...

``--init`` adds, per checkpoint, the same policy type and config freshly initialised (seed 0).
``--heldout_root <dataset>`` adds the action head's training loss (the policy's own ``forward``, with its
condition noise, fixed diffusion noise and timesteps) on frames with a full past of the checkpoint's own
dataset against the same number of frames of another recording (other demos of the same task): a policy
that leans on a shortcut in its training demos fits them better than it fits others. The same on the
frames without a past (the first ``n_cond_steps`` of each episode: 10 demos give 80 of them, so fewer
than ``--loss_frames``), where x_rise reads the scene with the base query alone. ``denoise_*``: the same
frames' denoising error with the same noise and timesteps for every policy (``denoising_error``), the
figure to compare between a rise and an x_rise checkpoint.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch
from lerobot.configs.train import TrainPipelineConfig
from lerobot.datasets.factory import make_dataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.constants import ACTION
from lerobot.utils.import_utils import register_third_party_plugins

from lerobot_ximitator.core.conditions import READOUT_QUERIES


def load(pretrained: Path) -> tuple[TrainPipelineConfig, object]:
    cfg = TrainPipelineConfig.from_pretrained(pretrained)
    cfg.policy.pretrained_path = pretrained
    cfg.policy.device = "cpu"
    return cfg, make_dataset(cfg)


def frames_with_a_past(
    dataset, n_frames: int, n_past: int, seed: int = 0, with_past: bool = True
) -> list[int]:
    """Indices of frames at least n_past steps into their episode (``with_past=False``: fewer, the frames
    that have no past chunk), drawn at random over the dataset."""
    index = dataset.hf_dataset["frame_index"]
    ok = [i for i, f in enumerate(index) if (int(f) >= n_past) == with_past]
    g = torch.Generator().manual_seed(seed)
    return [ok[i] for i in torch.randperm(len(ok), generator=g)[:n_frames].tolist()]


@torch.no_grad()
def action_loss(policy, pre, dataset, frames: list[int], batch_size: int = 32, seed: int = 1234) -> float:
    """Mean action loss over ``frames`` in batches, each batch's diffusion noise from ``seed`` + its index."""
    losses = []
    for b, start in enumerate(range(0, len(frames), batch_size)):
        batch = pre(collate([dataset[i] for i in frames[start : start + batch_size]]))
        torch.manual_seed(seed + b)
        loss, info = policy.forward(batch)
        losses.append(info.get("loss_action", loss.item()))
    return sum(losses) / len(losses)


def condition_and_target(policy, batch: dict, readouts, past=None, read_past: str = "own") -> tuple:
    """The action head's condition for a preprocessed batch and what it should produce: (cond, target
    (B, H, A), valid (B, H)). An X- policy's condition reads the batch's true past poses (or ``past(poses)``,
    a changed copy), with no condition noise; a base policy's is its own. ``read_past``: "own" (a row reads
    its past where it has a full one, as in training), "all" (every row reads its past window, also a frame
    fewer than N steps into its episode, whose window LeRobot pads with the episode's first frame: for an
    object at rest until then, the past it would have had) or "none" (every row reads the base query)."""
    x = getattr(policy, "interaction", None)
    if x is None:
        return policy.base_condition(readouts), batch[ACTION], ~batch[f"{ACTION}_is_pad"]
    chunks = policy.split_training_batch(batch, mask_padding=True)
    flags = {"own": chunks.has_past, "all": torch.ones_like(chunks.has_past),
             "none": torch.zeros_like(chunks.has_past)}[read_past]  # fmt: skip
    has_past, _ = x.gate(flags, training=False)
    poses = chunks.past_poses if past is None else past(chunks.past_poses)
    return x.action_condition(readouts, poses, has_past), chunks.target_actions, chunks.valid_actions


@torch.no_grad()
def denoising_error(
    policy, pre, dataset, frames: list[int], batch_size: int = 32, n_levels: int = 10
) -> float:
    """The action head's denoising error on ``frames``, the same draws for every policy: each row's
    target chunk noised with one fixed noise (seeded by batch) at ``n_levels`` timesteps spread over the
    schedule, no condition noise, padded steps left out. ``action_loss`` goes through the policy's own
    ``forward``, whose draws depend on the policy (x_rise draws condition noise first); this does not, so
    its figures compare a rise checkpoint with an x_rise one on the same frames."""
    head = policy.action_head
    steps = head.scheduler.config.num_train_timesteps
    levels = torch.linspace(0, steps - 1, n_levels).round().long()
    total, rows = 0.0, 0
    for b, start in enumerate(range(0, len(frames), batch_size)):
        batch = pre(collate([dataset[i] for i in frames[start : start + batch_size]]))
        cond, target, valid = condition_and_target(policy, batch, policy.encode(batch))
        if head.dim != target.shape[-1]:
            raise ValueError(f"the action head denoises {head.dim} dims, the target has {target.shape[-1]}")
        noise = torch.randn(target.shape, generator=torch.Generator().manual_seed(b))
        err = sum(
            head.loss(target, cond, valid, noise=noise, timesteps=torch.full((target.shape[0],), int(t)))
            for t in levels
        )
        total += (err / len(levels)).sum().item()
        rows += target.shape[0]
    return total / rows


def collate(items: list[dict]) -> dict:
    return {
        k: torch.stack([it[k] for it in items]) for k in items[0] if isinstance(items[0][k], torch.Tensor)
    }


def attention_stats(layer, query: torch.Tensor, memory, pos, padding_mask) -> tuple[float, float, float]:
    """First decoder layer's cross-attention for queries (B, d): (entropy / log(tokens), exp(entropy),
    tokens), averaged over rows and heads. Recomputes the layer's first two sublayers with weights on."""
    query_pos = query.unsqueeze(1)
    x = torch.zeros_like(query_pos)
    q = x + query_pos
    x = layer.norms[0](x + layer.self_attn(q, q, x, need_weights=False)[0])
    _, w = layer.cross_attn(
        x + query_pos, memory + pos, memory, key_padding_mask=padding_mask, need_weights=True,
        average_attn_weights=False,
    )  # fmt: skip
    w = w.squeeze(2)  # (B, heads, T)
    entropy = -(w.clamp_min(1e-12).log() * w).sum(-1)  # (B, heads)
    tokens = (~padding_mask).sum(-1).float()  # (B,)
    frac = (entropy / tokens.log().unsqueeze(-1)).mean().item()
    return frac, entropy.exp().mean().item(), tokens.mean().item()


def executed_actions(policy, cond: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """(B, d) conditions, (B, H, A) initial noise -> the (B, K, A) executed steps, normalised units."""
    start = policy.config.n_obs_steps - 1
    return policy.action_head.sample(cond, noise=noise)[:, start : start + policy.config.n_action_steps]


def rms_shift(a: torch.Tensor, b: torch.Tensor) -> float:
    """(B, K, A) each -> RMS over steps and dims of a - b, averaged over rows."""
    return (a - b).pow(2).mean(dim=(1, 2)).sqrt().mean().item()


@torch.no_grad()
def probe(policy, batch: dict, label: str) -> dict:
    """One checkpoint's figures on one batch (B rows); a rise checkpoint gets the learned query's only."""
    readouts = policy.encode(batch)
    learned = readouts.query
    x = getattr(policy, "interaction", None)

    # the encoder memory again, to recompute the first layer's attention with its weights
    captured = {}

    def grab(module, args):
        captured["args"] = args

    hook = policy.transformer.decoder_layers[0].register_forward_pre_hook(grab)
    readouts.decode(learned)
    hook.remove()
    _, _, memory, pos, padding_mask = captured["args"]
    layer = policy.transformer.decoder_layers[0]

    r_base = readouts.base
    out = {"checkpoint": label, "policy": policy.name, "rows": int(learned.shape[0])}
    out["query_norm_learned"] = learned.norm(dim=-1).mean().item()
    queries = [("learned", learned)]
    if x is not None:
        mode = x.cond.query
        past = policy.split_training_batch(batch, mask_padding=False).past_poses  # (B, N, D), no noise
        phi = x.cond.phi_a(past)
        conditioned = READOUT_QUERIES[mode](phi, learned)
        shifted = READOUT_QUERIES[mode](x.cond.phi_a(past.roll(1, dims=0)), learned)  # another row's past
        r_own, r_other = readouts.decode(conditioned), readouts.decode(shifted)
        out.update(readout_query=mode, mode=policy.config.interaction.mode)
        out["phi_norm"] = phi.norm(dim=-1).mean().item()
        out["query_norm_conditioned"] = conditioned.norm(dim=-1).mean().item()
        queries.append(("conditioned", conditioned))
    for name, q in queries:
        frac, eff, tokens = attention_stats(layer, q, memory, pos, padding_mask)
        out[f"attn_entropy_frac_{name}"] = frac
        out[f"attn_effective_tokens_{name}"] = eff
        out["tokens"] = tokens
    out["base_shift_other_row"] = (r_base - r_base.roll(1, dims=0)).norm(dim=-1).mean().item()
    # one initial noise per row, the same for every condition of that row
    head = policy.action_head
    noise = torch.randn(
        (learned.shape[0], head.chunk_length, head.dim), generator=torch.Generator().manual_seed(0)
    )
    a_base = executed_actions(policy, r_base, noise)
    out["action_shift_base_other_row"] = rms_shift(
        a_base, executed_actions(policy, r_base.roll(1, dims=0), noise)
    )
    if x is not None:
        out["readout_shift_other_past"] = (r_own - r_other).norm(dim=-1).mean().item()
        out["readout_shift_other_row"] = (r_own - r_own.roll(1, dims=0)).norm(dim=-1).mean().item()
        out["cos_conditioned_vs_base"] = torch.cosine_similarity(r_own, r_base, dim=-1).mean().item()
        a_own = executed_actions(policy, r_own, noise)
        out["action_shift_other_past"] = rms_shift(a_own, executed_actions(policy, r_other, noise))
        out["action_shift_other_row"] = rms_shift(
            a_own, executed_actions(policy, r_own.roll(1, dims=0), noise)
        )
        out["action_shift_vs_base"] = rms_shift(a_own, a_base)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoints", nargs="+", type=Path)
    ap.add_argument("--frames", type=int, default=64)
    ap.add_argument("--init", action="store_true", help="also each config freshly initialised")
    ap.add_argument("--heldout_root", type=Path, help="another recording of the task: held-out action loss")
    ap.add_argument("--loss_frames", type=int, default=256, help="frames per dataset for the held-out loss")
    args = ap.parse_args()
    register_third_party_plugins()
    torch.manual_seed(0)
    for pretrained in args.checkpoints:
        cfg, dataset = load(pretrained)
        pre, _ = make_pre_post_processors(cfg.policy, pretrained_path=str(pretrained))
        policies = [(str(pretrained), make_policy(cfg.policy, ds_meta=dataset.meta))]
        if args.init:
            torch.manual_seed(0)
            cfg.policy.pretrained_path = None
            policies.append(
                (f"{pretrained} (freshly initialised)", make_policy(cfg.policy, ds_meta=dataset.meta))
            )
        interaction = getattr(policies[0][1].config, "interaction", None)
        n_past = interaction.n_cond_steps if interaction is not None else 8  # rise: the same frames as x_rise
        batch = pre(collate([dataset[i] for i in frames_with_a_past(dataset, args.frames, n_past)]))
        heldout = None
        if args.heldout_root is not None:
            cfg.dataset.root = str(args.heldout_root)
            cfg.dataset.repo_id = f"local/{args.heldout_root.name}"
            heldout = make_dataset(cfg)
        for label, policy in policies:
            policy.eval()
            out = probe(policy, batch, label)
            if heldout is not None:
                own = action_loss(
                    policy, pre, dataset, frames_with_a_past(dataset, args.loss_frames, n_past, 1)
                )
                other = action_loss(
                    policy, pre, heldout, frames_with_a_past(heldout, args.loss_frames, n_past, 1)
                )
                out.update(heldout=args.heldout_root.name, action_loss_own=own, action_loss_heldout=other)
                out["action_loss_heldout_over_own"] = other / own
                # the first frames of each episode, where the policy has no past and uses the base readout
                own = action_loss(
                    policy, pre, dataset, frames_with_a_past(dataset, args.loss_frames, n_past, 1, False)
                )
                other = action_loss(
                    policy, pre, heldout, frames_with_a_past(heldout, args.loss_frames, n_past, 1, False)
                )
                out.update(action_loss_no_past_own=own, action_loss_no_past_heldout=other)
                for name, past in (("", True), ("_no_past", False)):
                    for where, data in (("own", dataset), ("heldout", heldout)):
                        frames = frames_with_a_past(data, args.loss_frames, n_past, 1, past)
                        out[f"denoise{name}_{where}"] = denoising_error(policy, pre, data, frames)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in out.items()}))


if __name__ == "__main__":
    main()
