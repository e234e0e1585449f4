import pytest
import torch

from lerobot_ximitator.core.conditions import AddFusion
from lerobot_ximitator.core.interaction import (
    InteractionConfig,
    PoseActionInteraction,
    pose_noise_std,
)
from lerobot_ximitator.core.window import ChunkWindow


def test_window_indices_and_split_follow_design_time_indexing():
    w = ChunkWindow(n_cond_steps=8, target_start=-1, horizon=16)  # X-DP3 defaults
    assert w.indices == list(range(-8, 15))
    frames = torch.tensor(w.indices).reshape(1, -1, 1)
    past, target = w.split(frames)
    assert past.flatten().tolist() == list(range(-8, 0))  # action[t-N .. t-1]
    assert target.flatten().tolist() == list(range(-1, 15))  # from the first obs frame, H steps


def test_window_when_n_is_shorter_than_the_observation_offset():
    w = ChunkWindow(n_cond_steps=1, target_start=-2, horizon=8)
    past, target = w.split(torch.tensor(w.indices).reshape(1, -1, 1))
    assert past.flatten().tolist() == [-1] and target.flatten().tolist() == list(range(-2, 6))


def test_padded_window_gives_no_past_sample():
    w = ChunkWindow(4, -1, 8)
    is_pad = torch.zeros(3, len(w.indices), dtype=torch.bool)
    is_pad[1, 0] = True  # conditional step before the episode start
    is_pad[2, -1] = True  # only a target step after the episode end: still has a past
    assert w.has_past(is_pad).tolist() == [True, False, True]


def test_add_fusion_degrades_to_f_vis_without_past():
    f_vis, feat = torch.randn(2, 5), torch.randn(2, 5)
    out = AddFusion()(f_vis, feat, torch.tensor([True, False]))
    assert torch.allclose(out[0], f_vis[0] + feat[0]) and torch.equal(out[1], f_vis[1])


def test_no_past_conditions_do_not_depend_on_the_chunks():
    inter = PoseActionInteraction(
        InteractionConfig(fusion="add", n_cond_steps=4), action_dim=4, pose_dim=9, feature_dim=32, horizon=16
    )
    f_vis = torch.randn(2, 32)
    no_past = torch.zeros(2, dtype=torch.bool)
    a1, p1 = inter.conditions(f_vis, torch.randn(2, 4, 4), torch.randn(2, 4, 9), no_past)
    a2, p2 = inter.conditions(f_vis, torch.randn(2, 4, 4), torch.randn(2, 4, 9), no_past)
    assert torch.equal(a1, f_vis) and torch.equal(a1, a2) and torch.equal(p1, p2)
    with_past = torch.ones(2, dtype=torch.bool)
    a3, _ = inter.conditions(f_vis, torch.randn(2, 4, 4), torch.randn(2, 4, 9), with_past)
    assert not torch.allclose(a3, f_vis)


def test_condition_noise_has_configured_std_per_part():
    cfg = InteractionConfig(
        fusion="add", action_noise_std=0.05, translation_noise_std=0.2, rotation_noise_std=0.1
    )
    std = pose_noise_std(18, 0.2, 0.1)
    assert torch.allclose(std, torch.tensor(([0.2] * 3 + [0.1] * 6) * 2))
    inter = PoseActionInteraction(cfg, 4, 18, 16, 16)
    torch.manual_seed(0)
    a, p = inter.augment(torch.zeros(4000, 8, 4), torch.zeros(4000, 8, 18))
    assert abs(a.std().item() - 0.05) < 0.002
    assert abs(p[..., :3].std().item() - 0.2) < 0.005 and abs(p[..., 3:9].std().item() - 0.1) < 0.003


def test_pose_head_is_lighter_than_dp3_action_head():
    from lerobot_ximitator.core.diffusion_head import DiffusionChunkHead, DiffusionHeadConfig

    inter = PoseActionInteraction(InteractionConfig(fusion="add"), 4, 9, 256, 16)
    action_head = DiffusionChunkHead(4, 16, 256, DiffusionHeadConfig())
    n_pose = sum(p.numel() for p in inter.pose_head.parameters())
    n_action = sum(p.numel() for p in action_head.parameters())
    assert n_pose < n_action / 3


def test_head_loss_on_given_noise_and_timesteps_is_the_same_draw_every_call():
    """The probes compare two checkpoints' denoising error on equal draws: with ``noise`` and
    ``timesteps`` given, the loss must not depend on the global RNG, and must be the MSE at those draws."""
    from common import small_head

    from lerobot_ximitator.core.diffusion_head import DiffusionChunkHead

    torch.manual_seed(0)
    head = DiffusionChunkHead(3, 8, 16, small_head()).eval()
    target, cond = torch.randn(4, 8, 3), torch.randn(4, 16)
    noise, t = torch.randn(4, 8, 3), torch.tensor([0, 10, 50, 99])
    valid = torch.ones(4, 8, dtype=torch.bool)
    valid[1, 5:] = False
    with torch.no_grad():
        torch.manual_seed(1)
        first = head.loss(target, cond, valid, noise=noise, timesteps=t)
        torch.manual_seed(2)
        again = head.loss(target, cond, valid, noise=noise, timesteps=t)
        drawn = head.loss(target, cond, valid)
        pred = head.unet(head.scheduler.add_noise(target, noise, t), t, global_cond=cond)
    goal = target if head.config.prediction_type == "sample" else noise
    mask = valid.unsqueeze(-1).float()
    by_hand = ((pred - goal) ** 2 * mask).sum(dim=(1, 2)) / (mask.sum(dim=(1, 2)) * 3)
    assert torch.equal(first, again) and torch.allclose(first, by_hand, atol=1e-6)
    assert not torch.allclose(first, drawn)  # without them it draws its own


def test_trailing_spacing_starts_every_sampler_from_the_last_training_timestep():
    """One "trailing" step is the x0 prediction from pure noise at t = T-1 (x_act's pose head); with
    diffusers' default "leading" spacing one step would run the model at t = 0 on pure noise."""
    from lerobot_ximitator.core.diffusion_head import DiffusionChunkHead, PoseHeadConfig

    seen = []
    for spacing, steps in (("trailing", 1), ("trailing", 2), ("leading", 1)):
        head = DiffusionChunkHead(
            9, 16, 8, PoseHeadConfig(num_inference_steps=steps, timestep_spacing=spacing)
        )
        real = head.unet.forward
        head.unet.forward = lambda x, t, global_cond, real=real: (
            seen.append(t.tolist()) or real(x, t, global_cond)
        )
        head.sample(torch.zeros(2, 8))
    assert seen == [[99, 99], [99, 99], [49, 49], [0, 0]]


# --- readout (X-RISE's Cond) -------------------------------------------------------------------


def _readouts(batch: int, d: int, seed: int = 0):
    """A stand-in for a transformer decoder over a per-row memory: readout = tanh(query @ W + memory)."""
    from lerobot_ximitator.core.conditions import Readouts

    g = torch.Generator().manual_seed(seed)
    memory, weight = torch.randn(batch, d, generator=g), torch.randn(d, d, generator=g)
    base, learned = torch.randn(batch, d, generator=g), torch.randn(batch, d, generator=g)
    calls = []

    def decode(query):
        calls.append(query.shape)
        return torch.tanh(query @ weight + memory)

    return Readouts(base=base, decode=decode, query=learned), calls


def test_readout_cond_uses_the_projected_past_as_the_decoder_query_and_the_base_readout_without_past():
    inter = PoseActionInteraction(
        InteractionConfig(fusion="readout", n_cond_steps=4, projector_hidden_dim=16, projector_num_layers=2),
        action_dim=4, pose_dim=9, feature_dim=32, horizon=16,
    )  # fmt: skip
    cond = inter.cond
    assert cond.pose_cond_dim == 32 and isinstance(cond.phi_a.net[1], torch.nn.ReLU)
    context, calls = _readouts(3, 32)
    past_actions, past_poses = torch.randn(3, 4, 4), torch.randn(3, 4, 9)
    has_past = torch.tensor([True, False, True])
    action_cond, pose_cond = inter.conditions(context, past_actions, past_poses, has_past)
    # rows with a past: the decoder's readout for phi(past), with nothing of the base readout added
    assert torch.equal(action_cond[has_past], context.decode(cond.phi_a(past_poses))[has_past])
    assert torch.equal(pose_cond[has_past], context.decode(cond.phi_p(past_actions))[has_past])
    # the row without a past: exactly the base readout, whatever its past chunk holds
    assert torch.equal(action_cond[1], context.base[1]) and torch.equal(pose_cond[1], context.base[1])
    other, _ = inter.conditions(context, past_actions * 5, past_poses * 5, has_past)
    assert torch.equal(other[1], context.base[1]) and not torch.allclose(other[0], action_cond[0])
    # no row has a past: the decoder is not run at all
    calls.clear()
    a, p = inter.conditions(context, past_actions, past_poses, torch.zeros(3, dtype=torch.bool))
    assert calls == [] and torch.equal(a, context.base) and torch.equal(p, context.base)


def test_readout_query_options_add_to_or_rescale_to_the_learned_query():
    def interaction(readout_query):
        torch.manual_seed(0)
        return PoseActionInteraction(
            InteractionConfig(fusion="readout", n_cond_steps=4, projector_num_layers=2, readout_query=readout_query),
            action_dim=4, pose_dim=9, feature_dim=32, horizon=16,
        )  # fmt: skip

    context, _ = _readouts(3, 32)
    past_poses, has_past = torch.randn(3, 4, 9), torch.tensor([True, True, False])
    seen = []
    decode = context.decode
    context.decode = lambda q: (seen.append(q), decode(q))[1]
    replace, residual, rescaled = (interaction(m) for m in ("replace", "residual", "rescaled"))
    phi = replace.cond.phi_a(past_poses)  # same seed: the three phi_a are the same network
    out = residual.action_condition(context, past_poses, has_past)
    assert torch.allclose(seen[-1], context.query + phi)
    assert torch.equal(out[2], context.base[2])  # no past: the base readout, as with "replace"
    rescaled.action_condition(context, past_poses, has_past)
    assert torch.allclose(seen[-1].norm(dim=-1), context.query.norm(dim=-1))  # the learned query's norm
    assert torch.allclose(
        torch.nn.functional.cosine_similarity(seen[-1], phi, dim=-1), torch.ones(3)
    )  # phi's direction
    replace.action_condition(context, past_poses, has_past)
    assert torch.equal(seen[-1], phi)
    with pytest.raises(ValueError, match="readout_query must be one of"):
        InteractionConfig(fusion="readout", readout_query="sum").validate(16)
    with pytest.raises(ValueError, match="applies to fusion 'readout'"):
        InteractionConfig(fusion="add", readout_query="residual").validate(16)


def test_readout_cond_gradients_reach_phi_only_through_rows_with_a_past():
    inter = PoseActionInteraction(
        InteractionConfig(fusion="readout", n_cond_steps=4, projector_num_layers=2), 4, 9, 32, 16
    )
    context, _ = _readouts(2, 32)
    past_poses = torch.randn(2, 4, 9, requires_grad=True)
    out = inter.action_condition(context, past_poses, torch.tensor([True, False]))
    out.sum().backward()
    assert past_poses.grad[0].abs().sum() > 0 and torch.equal(past_poses.grad[1], torch.zeros(4, 9))
