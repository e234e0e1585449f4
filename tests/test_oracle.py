"""The paper's oracle (appendix B): true (or noisy true) past poses in place of the policy's own."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from common import env_obs, install_frame_index_chunks, make_policy, small_head

from lerobot_ximitator.core.interaction import InteractionConfig
from lerobot_ximitator.diagnostics import OraclePastPoses
from lerobot_ximitator.pose import perturb_pose9d, rotation_error, translation_error
from lerobot_ximitator.processing import normalize_pose, unnormalize_pose

IDENTITY_R6D = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]


def _processors(policy):
    from lerobot_ximitator.policies.x_dp3.processor_x_dp3 import make_x_dp3_pre_post_processors

    stats = {
        "observation.object_pose": {
            "min": torch.tensor([-1.0, -2.0, 0.0] + [-1.0] * 6),
            "max": torch.tensor([30.0, 2.0, 1.0] + [1.0] * 6),
        },  # fmt: skip
        "action": {"min": -torch.ones(4), "max": torch.ones(4)},
    }
    return make_x_dp3_pre_post_processors(policy.config, stats)[0]


def _true_pose(t: int, batch: int) -> np.ndarray:
    """Frame t's pose: translation (t / 10 + row, 0, 0.5), no rotation."""
    rows = np.arange(batch, dtype=np.float32)[:, None]
    return np.concatenate([t / 10 + rows, np.zeros((batch, 1)), np.full((batch, 1), 0.5),
                           np.tile(IDENTITY_R6D, (batch, 1))], axis=1).astype(np.float32)  # fmt: skip


@pytest.mark.parametrize(("k", "n"), [(8, 8), (3, 8), (12, 4)])
def test_gt_oracle_conditions_each_chunk_on_the_true_poses_of_frames_t_minus_n_to_t_minus_1(k, n):
    policy = make_policy(
        "x_dp3", n_action_steps=k, interaction=InteractionConfig(n_cond_steps=n, pose_head=small_head())
    ).eval()
    pre = _processors(policy)
    stub = install_frame_index_chunks(policy)
    truth = OraclePastPoses(pre, n, noise=None, seed=0)
    batch = 2
    for t in range(3 * max(k, n) + 1):
        stub.now = t
        truth.before_step(policy)
        policy.select_action(env_obs(batch, seed=t))
        truth.after_step(_true_pose(t, batch))
    checked = 0
    for call in stub.calls:
        t = call["t"]
        if not call["has_past"].any():
            continue
        want = normalize_pose(
            pre, torch.from_numpy(np.stack([_true_pose(f, batch) for f in range(t - n, t)], 1))
        )
        assert torch.allclose(call["past_poses"], want), f"past poses at t={t}"
        assert not torch.equal(call["past_actions"], want[..., :4])  # the actions stay the policy's own
        checked += 1
    assert checked >= 2


def test_normalize_pose_inverts_unnormalize_pose():
    policy = make_policy("x_dp3")
    pre = _processors(policy)
    pose = torch.rand(5, 9) * 2 - 1
    assert torch.allclose(normalize_pose(pre, unnormalize_pose(pre, pose)), pose, atol=1e-6)


def test_perturbation_keeps_rotations_and_has_the_asked_size():
    g = torch.Generator().manual_seed(0)
    pose = torch.tensor([[0.1, 0.2, 0.3] + IDENTITY_R6D] * 4000, dtype=torch.float64)
    assert torch.allclose(perturb_pose9d(pose, 0.0, 0.0, generator=g), pose)
    noisy = perturb_pose9d(pose, 0.2, 0.02, generator=g)
    # |w| of w ~ N(0, s^2 I_3) has mean s * sqrt(8 / pi): the geodesic angle of exp([w]x) is |w|
    assert rotation_error(noisy, pose).mean().item() == pytest.approx(0.2 * math.sqrt(8 / math.pi), rel=0.03)
    assert translation_error(noisy, pose).mean().item() == pytest.approx(
        0.02 * math.sqrt(8 / math.pi), rel=0.03
    )
    r = noisy[:, 3:9].reshape(-1, 2, 3)
    assert torch.allclose(r.norm(dim=-1), torch.ones(4000, 2, dtype=torch.float64))  # unit columns
    assert torch.allclose((r[:, 0] * r[:, 1]).sum(-1), torch.zeros(4000, dtype=torch.float64), atol=1e-9)
