"""The time indexing of every X- policy at inference, pinned with chunks whose values are frame indices.

``generate_actions`` (the one method each X- policy implements) and the pose branch are replaced by
stubs that return, for a chunk predicted at frame t, actions and poses equal to the absolute frame
index of each chunk step (``t + target_start + j``, plus a per-row offset). Everything else is the
policy's own code: the observation queues, the executed slice, the history of executed chunks (with
the pose branch in the background, as by default) and ``current_pose``.
So the test asserts, for several (K, N):

* the action returned at step t is frame t, and ``current_pose`` at step t is the pose of frame t;
* the condition of every chunk is exactly frames t-N .. t-1 (actions and poses);
* ``has_past`` is the training rule (no conditional frame before the episode start).

Every X- policy type is in ``X_POLICIES``; the test is the same for each.
"""

from __future__ import annotations

import pytest
import torch
from common import (
    ROW_OFFSET,
    env_obs,
    install_frame_index_chunks,
    make_policy,
    make_rise,
    make_x_act,
    x_act_env_obs,
)

from lerobot_ximitator.core.interaction import InteractionConfig


def _x_dp3(n_action_steps: int, n_cond_steps: int):
    from common import small_head

    return make_policy(
        "x_dp3",
        n_action_steps=n_action_steps,
        interaction=InteractionConfig(n_cond_steps=n_cond_steps, pose_head=small_head()),
    )


def _x_act(n_action_steps: int, n_cond_steps: int):
    from common import small_head

    return make_x_act(
        n_action_steps=n_action_steps,
        interaction=InteractionConfig(fusion="concat", n_cond_steps=n_cond_steps, pose_head=small_head()),
    )


def _x_rise(n_action_steps: int, n_cond_steps: int):
    from common import small_head

    return make_rise(
        "x_rise",
        n_action_steps=n_action_steps,
        interaction=InteractionConfig(n_cond_steps=n_cond_steps, pose_head=small_head()),
    )


# policy type -> (builder(K, N), env observation builder(batch, seed))
X_POLICIES = {"x_dp3": (_x_dp3, env_obs), "x_act": (_x_act, x_act_env_obs), "x_rise": (_x_rise, env_obs)}
K_N = [(8, 8), (3, 8), (12, 4), (15, 8), (8, 16)]  # (8, 16): the n_sweep protocol's N = 16 spans two chunks


def _expected(t: int, batch: int, dim: int) -> torch.Tensor:
    return (t + torch.arange(batch, dtype=torch.float32) * ROW_OFFSET)[:, None].expand(batch, dim)


def _check_conditions(policy, calls: list[dict], n: int, batch: int) -> None:
    window = policy.config.window
    for call in calls:
        t = call["t"]
        # training rule: a sample at frame t has a past iff none of its conditional frames is padding
        is_pad = torch.tensor([[t + i < 0 for i in window.indices]])
        assert call["has_past"].tolist() == [bool(window.has_past(is_pad))] * batch, f"has_past at t={t}"
        if t >= n:
            want = torch.stack([_expected(t - n + i, batch, 1)[:, 0] for i in range(n)], dim=1)  # (B, N)
            for key in ("past_actions", "past_poses"):
                got = call[key]
                assert torch.equal(got, want[..., None].expand_as(got)), f"{key} at t={t}: {got[:, :, 0]}"


@pytest.mark.parametrize("policy_type", sorted(X_POLICIES))
@pytest.mark.parametrize(("k", "n"), K_N)
def test_select_action_time_indexing(policy_type, k, n):
    build, env_obs = X_POLICIES[policy_type]
    policy = build(k, n).eval()
    action_dim = policy.config.action_feature.shape[0]
    stub = install_frame_index_chunks(policy)
    batch, steps = 2, 3 * max(k, n) + 2
    for t in range(steps):
        stub.now = t
        action = policy.select_action(env_obs(batch, seed=t))
        assert torch.equal(action, _expected(t, batch, action_dim)), f"action at t={t}"
        assert torch.equal(policy.current_pose, _expected(t, batch, policy.config.pose_dim)), f"pose at t={t}"
    assert [c["t"] for c in stub.calls] == list(range(0, steps, k))  # a new chunk every K steps
    _check_conditions(policy, stub.calls, n, batch)

    policy.reset()  # a new episode: no past again, and the clock restarts
    stub.calls.clear()
    stub.now = 0
    policy.select_action(env_obs(batch))
    assert not stub.calls[0]["has_past"].any()


@pytest.mark.parametrize("policy_type", sorted(X_POLICIES))
@pytest.mark.parametrize(("k", "n"), K_N)
def test_predict_action_chunk_time_indexing(policy_type, k, n):
    """The chunk API (LeRobot's async policy server): each call is one chunk of K executed steps."""
    build, env_obs = X_POLICIES[policy_type]
    policy = build(k, n).eval()
    action_dim = policy.config.action_feature.shape[0]
    stub = install_frame_index_chunks(policy)
    batch = 2
    for call in range(4):
        stub.now = t = call * k
        chunk = policy.predict_action_chunk(env_obs(batch, seed=call))
        assert chunk.shape == (batch, k, action_dim)
        want = torch.stack([_expected(t + j, batch, action_dim) for j in range(k)], dim=1)
        assert torch.equal(chunk, want), f"chunk at t={t}"
    _check_conditions(policy, stub.calls, n, batch)
