"""History of executed chunks: the condition of the next chunk at inference.

At inference an X- policy has no pose estimator: the "previous pose chunk" that conditions the
action branch is the policy's own prediction, and the "previous action chunk" that conditions the
pose branch is what it actually executed. After every predicted chunk the policy appends, per
batch row, the predicted actions and poses of the steps it will execute; the condition for the
next chunk is the last ``n_cond_steps`` of them.

The buffer is a rolling window, so any number of executed steps per chunk works: with
``n_action_steps >= n_cond_steps`` a single chunk fills it, with fewer the condition becomes
available once enough steps have accumulated. Until then the row has "no past", exactly like a
training sample whose conditional window reaches before the episode start.
"""

from __future__ import annotations

import torch
from torch import Tensor


class ChunkHistory:
    """Per-batch-row rolling buffer of the last ``n_cond_steps`` executed (action, pose) steps.

    Not an ``nn.Module``: this is inference-time state, never saved with the weights.
    Cleared by :meth:`reset`. Rows never mix: every tensor is indexed by batch row, and a change of
    batch size between calls (a new set of episodes) is an error unless :meth:`reset` was called.
    """

    def __init__(self, n_cond_steps: int):
        if n_cond_steps < 1:
            raise ValueError(f"n_cond_steps must be >= 1, got {n_cond_steps}")
        self.n_cond_steps = n_cond_steps
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next chunk of every row is a first chunk (no past)."""
        self.actions: Tensor | None = None  # (B, N, action_dim)
        self.poses: Tensor | None = None  # (B, N, pose_dim)
        self.num_steps: Tensor | None = None  # (B,) long: steps executed since the reset (the frame index)

    @property
    def num_filled(self) -> Tensor | None:
        """(B,) long: valid steps in each row's window, <= N."""
        return None if self.num_steps is None else self.num_steps.clamp(max=self.n_cond_steps)

    @property
    def batch_size(self) -> int | None:
        return None if self.actions is None else self.actions.shape[0]

    def append(self, actions: Tensor, poses: Tensor) -> None:
        """Record the steps that are about to be executed.

        Args:
            actions: (B, K, action_dim) predicted actions of the K executed steps (normalised space).
            poses: (B, K, pose_dim) predicted poses of the same K steps (normalised space).
        """
        if actions.ndim != 3 or poses.ndim != 3 or actions.shape[:2] != poses.shape[:2]:
            raise ValueError(
                f"expected actions (B, K, Da) and poses (B, K, Dp) with equal B, K; got "
                f"{tuple(actions.shape)} and {tuple(poses.shape)}"
            )
        batch, steps = actions.shape[:2]
        if self.actions is None:
            n = self.n_cond_steps
            self.actions = actions.new_zeros(batch, n, actions.shape[-1])
            self.poses = poses.new_zeros(batch, n, poses.shape[-1])
            self.num_steps = torch.zeros(batch, dtype=torch.long, device=actions.device)
        elif batch != self.batch_size:
            raise ValueError(
                f"batch size changed from {self.batch_size} to {batch} without reset(); call "
                "policy.reset() when a new set of episodes starts"
            )
        # Shift left and write the newest steps at the end: the window always ends at the last
        # executed step, whatever K is.
        self.actions = torch.cat([self.actions, actions.detach()], dim=1)[:, -self.n_cond_steps :]
        self.poses = torch.cat([self.poses, poses.detach()], dim=1)[:, -self.n_cond_steps :]
        self.num_steps = self.num_steps + steps

    def condition(
        self, batch_size: int, action_dim: int, pose_dim: int, device: torch.device, dtype: torch.dtype
    ) -> tuple[Tensor, Tensor, Tensor]:
        """The condition for the next chunk.

        Returns:
            past_actions: (B, N, action_dim), zeros where there is no past.
            past_poses: (B, N, pose_dim), zeros where there is no past.
            has_past: (B,) bool, True where a full window of N executed steps exists.
        """
        if self.actions is None:
            n = self.n_cond_steps
            return (
                torch.zeros(batch_size, n, action_dim, device=device, dtype=dtype),
                torch.zeros(batch_size, n, pose_dim, device=device, dtype=dtype),
                torch.zeros(batch_size, dtype=torch.bool, device=device),
            )
        if batch_size != self.batch_size:
            raise ValueError(
                f"batch size changed from {self.batch_size} to {batch_size} without reset(); call "
                "policy.reset() when a new set of episodes starts"
            )
        return self.actions, self.poses, self.num_steps >= self.n_cond_steps
