"""The bidirectional action-pose interaction shared by every X- policy (paper, section 3.2):

    A_t = F_a( Cond_a( phi_a(P_prev), F_vis_t ) )     # actions conditioned on past poses
    P_t = F_p( Cond_p( phi_p(A_prev), F_vis_t ) )     # poses conditioned on past actions

This module holds the pieces that do not depend on the base policy: condition-noise augmentation,
the lightweight pose head and the history of executed chunks, bundled with phi and Cond
(:mod:`lerobot_ximitator.core.conditions`, chosen by ``interaction.fusion``) in
:class:`PoseActionInteraction`. A base policy supplies F_vis and its action head; everything else
comes from here. The training window is :mod:`lerobot_ximitator.core.window`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor, nn

from lerobot_ximitator.core.background import PendingChunk, PoseJob, pose_generator
from lerobot_ximitator.core.conditions import CONDS, READOUT_QUERIES, CascadeCond
from lerobot_ximitator.core.diffusion_head import DiffusionChunkHead, PoseHeadConfig
from lerobot_ximitator.core.history import ChunkHistory
from lerobot_ximitator.core.modes import MODES, SampledPoses
from lerobot_ximitator.pose import POSE_DIM, num_objects


@dataclass
class InteractionConfig:
    """Settings of the pose branch and of the interaction, shared by every X- policy.

    Args:
        n_cond_steps: N, the length of the previous action / pose chunk that conditions the other
            branch. Independent of the horizon and of ``n_action_steps`` (the history is rolling).
        pose_head: size and noise schedule of the lightweight pose diffusion head.
        pose_loss_weight: lambda in L = L_action + lambda * L_pose.
        action_noise_std: std of the Gaussian noise added to the ground-truth past ACTION chunk in
            training, in the base policy's normalised action units: x_dp3 and x_rise normalise actions
            min-max to [-1, 1] (0.05 is 2.5% of each dimension's range); x_act, like ACT, by mean and
            std (0.05 is 0.05 standard deviations of each dimension).
        translation_noise_std: same for the pose translation, in normalised units (translations are
            min-max normalised to [-1, 1] per axis).
        rotation_noise_std: same for the 6-d rotation part, in units of rotation-matrix entries
            (the rotation columns are not rescaled by normalisation; they lie in [-1, 1]).
        fusion: the Cond operator and its phi (see :mod:`lerobot_ximitator.core.conditions`):
            "add" = F_vis + MLP(chunk) (X-DP3); "concat" = per-step tokens refined by self- and
            cross-attention, joining the base transformer's input (X-ACT); "readout" = MLP(chunk) as
            the readout query of the base's transformer decoder (X-RISE). None = the policy type's
            own (each type supports the values its base can take).
        projector_hidden_dim: hidden width of the "add" / "readout" phi MLP.
        readout_query: "readout" only, how phi(chunk) makes the decoder's query: "replace" (the
            authors' X-RISE: the query is phi(chunk)); "residual" (the base's learned query plus
            phi(chunk), so rows with and without a past train one query); "rescaled" (phi(chunk)
            scaled per row to the learned query's norm: at initialisation phi's output is about 7x
            weaker than RISE's N(0, 1) query). See :data:`~.conditions.READOUT_QUERIES`.
        projector_num_layers: number of Linear layers of that MLP; None = the fusion's own (add: 3,
            as the paper's X-DP3; readout: 2, Linear-ReLU-Linear as the authors' X-RISE).
        condition_self_attention_layers: self-attention layers over the N condition tokens ("concat").
        condition_cross_attention_layers: cross-attention layers from the condition tokens to the
            visual tokens ("concat"). Width, heads and dropout are the base's.
        condition_dim_feedforward: feed-forward width of those layers ("concat"); None = the base's
            d_model. (ACT's FFN width would make X-ACT 1.30x ACT's parameters at the CPU preset;
            d_model keeps it at 1.19x: benchmarks/results/x_act_vs_act.txt.)
        mode: which past conditions which branch (:data:`~.modes.MODES`): "bidirectional" (the method),
            "past_pose_to_action" / "past_action_to_pose" (one way only), "sep_aux" (neither: both
            heads on F_vis, the pose head an auxiliary task), "hybrid" (each training batch, with
            probability ``hybrid_prob``, as bidirectional, otherwise as sep_aux; inference as sep_aux,
            the paper's "only keeps the action branch"). The pose head runs at inference in every mode
            (``current_pose``), on F_vis alone where its branch reads no past. "uni_aux": one
            diffusion head (the base's action head, widened) denoises [action, pose] per step from
            F_vis; "mba_cascade": the pose head samples the pose chunk from F_vis, and the action head
            is conditioned on ``cascade(F_vis, that chunk)`` (in training too: the pose head's own
            sample, not the ground truth, as MBA). Neither has an across-step history; both need a
            diffusion action head (x_dp3, x_rise).
        hybrid_prob: "hybrid" only: probability that a training batch uses the conditions.
        rest_past_prob: probability that a training sample fewer than N steps into its episode
            conditions the action branch on the past of an object at rest before the episode (the
            first pose repeated) instead of F_vis alone, so the past-conditioned path also trains on
            an episode's first frames (:func:`~.x_policy.at_rest_past`). 0: the paper's rule. The pose
            branch keeps its rule; inference is unchanged. None: the policy type's default, set when
            its config is built (x_rise and x_dp3 0.5, each measured better than 0 over three seeds,
            x_rise on door-open, x_dp3 on stick-push; x_act 0, the paper's rule, untested), so a checkpoint's
            config holds the number.
        action_past_from_step: inference only: the first frame of an episode whose chunk the action
            branch reads with the history's past; chunks that start earlier are read from F_vis alone,
            as a first chunk is. None: as soon as the history holds N executed steps (the paper's
            rule, and the one training teaches). The pose branch keeps that rule. On x_rise door-open
            (N = K = 8), 16 makes chunk 1 the no-past path's as well (docs/policies.md, "Reading the
            past later").
        cascade_hidden_dim: "mba_cascade" only: hidden width of the cascade MLP (None = F_vis's size).
        async_pose_branch: at inference, return a chunk's actions as soon as the action head is done
            and sample its pose chunk on a background thread while the environment steps (the pose
            chunk is needed only by the next chunk, K steps later). Results are bit-identical
            either way; False runs the two heads one after the other (see core/background.py).
    """

    n_cond_steps: int = 8
    pose_loss_weight: float = 1.0
    action_noise_std: float = 0.05
    translation_noise_std: float = 0.05
    rotation_noise_std: float = 0.1
    fusion: str | None = None
    projector_hidden_dim: int = 256
    readout_query: str = "replace"
    projector_num_layers: int | None = None
    condition_self_attention_layers: int = 1
    condition_cross_attention_layers: int = 1
    condition_dim_feedforward: int | None = None
    mode: str = "bidirectional"
    hybrid_prob: float = 0.5
    rest_past_prob: float | None = None
    action_past_from_step: int | None = None
    cascade_hidden_dim: int | None = None
    async_pose_branch: bool = True
    pose_head: PoseHeadConfig = field(default_factory=PoseHeadConfig)

    def validate(self, horizon: int) -> None:
        if not isinstance(self.n_cond_steps, int) or self.n_cond_steps < 1:
            raise ValueError(
                f"interaction.n_cond_steps (N) must be an integer >= 1, got {self.n_cond_steps!r}"
            )
        if self.mode not in MODES:
            raise ValueError(f"interaction.mode must be one of {sorted(MODES)}, got {self.mode!r}")
        if not 0.0 <= self.hybrid_prob <= 1.0:
            raise ValueError(f"interaction.hybrid_prob must be in [0, 1], got {self.hybrid_prob}")
        if self.rest_past_prob is not None and not 0.0 <= self.rest_past_prob <= 1.0:
            raise ValueError(f"interaction.rest_past_prob must be in [0, 1], got {self.rest_past_prob}")
        start = self.action_past_from_step
        if start is not None and (not isinstance(start, int) or isinstance(start, bool) or start < 0):
            raise ValueError(
                f"interaction.action_past_from_step must be an integer >= 0 or None, got {start!r}"
            )
        if self.pose_loss_weight < 0:
            raise ValueError(f"interaction.pose_loss_weight must be >= 0, got {self.pose_loss_weight}")
        for name in ("action_noise_std", "translation_noise_std", "rotation_noise_std"):
            if getattr(self, name) < 0:
                raise ValueError(f"interaction.{name} must be >= 0, got {getattr(self, name)}")
        if self.fusion is not None and self.fusion not in CONDS:
            raise ValueError(f"interaction.fusion must be one of {sorted(CONDS)}, got {self.fusion!r}")
        if self.readout_query not in READOUT_QUERIES:
            raise ValueError(
                f"interaction.readout_query must be one of {list(READOUT_QUERIES)}, got {self.readout_query!r}"
            )
        if self.readout_query != "replace" and self.fusion != "readout":
            raise ValueError(f"interaction.readout_query={self.readout_query!r} applies to fusion 'readout' "
                             f"(x_rise) only, not {self.fusion!r}")  # fmt: skip
        if self.projector_num_layers is not None and self.projector_num_layers < 1:
            raise ValueError(
                f"interaction.projector_num_layers must be >= 1 or None, got {self.projector_num_layers}"
            )
        if self.condition_cross_attention_layers < 1:
            raise ValueError(
                f"interaction.condition_cross_attention_layers must be >= 1, got {self.condition_cross_attention_layers}"
            )
        if self.condition_dim_feedforward is not None and self.condition_dim_feedforward < 1:
            raise ValueError(
                f"interaction.condition_dim_feedforward must be >= 1 or None, got {self.condition_dim_feedforward}"
            )
        if self.condition_self_attention_layers < 0:
            raise ValueError(
                "interaction.condition_self_attention_layers must be >= 0, got "
                f"{self.condition_self_attention_layers}"
            )
        self.pose_head.validate(horizon, "interaction.pose_head")


def pose_noise_std(pose_dim: int, translation_std: float, rotation_std: float) -> Tensor:
    """(pose_dim,) per-dimension noise std: translation std on [tx,ty,tz], rotation std on r6d, per object."""
    per_object = torch.tensor([translation_std] * 3 + [rotation_std] * (POSE_DIM - 3))
    return per_object.repeat(num_objects(pose_dim))


# --------------------------------------------------------------------------------------------
# The interaction module
# --------------------------------------------------------------------------------------------


class PoseActionInteraction(nn.Module):
    """Everything an X- policy adds to its base: phi_a, phi_p and Cond, the pose head and the history.

    Args:
        config: the interaction settings.
        action_dim: size of one action.
        pose_dim: 9n, size of one pose vector.
        feature_dim: size of F_vis: the base policy's global condition ("add"), or its token width
            d_model ("concat").
        horizon: H, length of the predicted pose chunk (same as the action chunk).
        n_heads, dropout: the base transformer's attention heads and dropout, used by "concat".
    """

    def __init__(
        self,
        config: InteractionConfig,
        action_dim: int,
        pose_dim: int,
        feature_dim: int,
        horizon: int,
        n_heads: int | None = None,
        dropout: float = 0.0,
    ):
        super().__init__()
        num_objects(pose_dim)  # raises a clear error if not 9n
        self.config = config
        self.action_dim = action_dim
        self.pose_dim = pose_dim
        if config.fusion not in CONDS:
            raise ValueError(
                f"interaction.fusion={config.fusion!r}: expected one of {sorted(CONDS)} (a policy config resolves "
                "None to its own default in __post_init__)"
            )
        self.mode = MODES[config.mode]  # the strategy of interaction.mode (a plain object, no weights)
        # uni_aux has no pose head and no phi: the (widened) action head predicts the poses too.
        self.cond = self.pose_head = self.cascade = None
        if self.mode.has_pose_head:
            self.cond = CONDS[config.fusion].from_config(
                config, action_dim, pose_dim, feature_dim, n_heads=n_heads, dropout=dropout
            )
            self.pose_head = DiffusionChunkHead(pose_dim, horizon, self.cond.pose_cond_dim, config.pose_head)
        if self.mode.has_cascade:
            self.cascade = CascadeCond(feature_dim, horizon, pose_dim, config.cascade_hidden_dim)
        self.register_buffer(
            "pose_noise_std",
            pose_noise_std(pose_dim, config.translation_noise_std, config.rotation_noise_std),
            persistent=False,
        )
        self._history = ChunkHistory(config.n_cond_steps)
        self._pending: PendingChunk | None = None  # the last chunk, not yet in the history
        self._current: PendingChunk | None = None  # the newest chunk, whose actions are being returned
        self._returned = 0  # how many of its actions select_action has returned
        # The paper's oracle (appendix B, lerobot-ximitator-pose-eval --oracle): (B, N, pose_dim)
        # normalised poses that replace the history's past poses in the next chunk's condition.
        self.past_pose_override: Tensor | None = None

    # --- inference state: the history of executed chunks -------------------------------------
    #
    # A new chunk is first *pending*: its executed actions are known, its poses may still be
    # sampled on the background thread (core/background.py). It joins the history in settle(),
    # on the caller's thread, before anything reads the history, so the history is never half
    # written and never stale.

    @property
    def history(self) -> ChunkHistory:
        """The executed chunks so far, the pending one included (waits for its poses)."""
        self.settle()
        return self._history

    def reset_inference(self) -> None:
        """Forget the history and any pending chunk: the next chunk of every row has no past."""
        if self._pending is not None:
            self._pending.job.discard()
        self._pending = self._current = None
        self._history.reset()

    def settle(self) -> None:
        """Wait for the pending chunk's poses and append the chunk to the history.

        If its pose job failed, the history is cleared (the next chunk has no past, rather than a
        stale one) and a RuntimeError says what failed.
        """
        pending, self._pending = self._pending, None
        if pending is None:
            return
        try:
            poses = pending.poses()
        except RuntimeError:
            self._history.reset()
            self._current = None
            raise
        self._history.append(pending.actions, poses)

    def start_chunk(
        self,
        actions: Tensor,
        context: Any,
        past_actions: Tensor,
        has_past: Tensor,
        executed: Callable[[Tensor], Tensor],
    ) -> None:
        """Record a new chunk's executed actions and start its pose branch (inline or in the background).

        Call :meth:`settle` before reading the condition of this chunk (``past``).

        Args:
            actions: (B, K, action_dim) the actions about to be executed (normalised).
            context: F_vis as the Cond takes it (see :meth:`predict_poses`).
            past_actions, has_past: this chunk's condition (B, N, action_dim), (B,).
            executed: the base policy's slice of the executed steps, (B, H, D) -> (B, K, D).
        """
        if self._pending is not None:
            raise RuntimeError("start_chunk() with a chunk still pending: call settle() first")
        generator = pose_generator(actions.device)  # seeded here, on the caller's thread

        def compute() -> Tensor:
            return executed(self.predict_poses(context, past_actions, has_past, generator))

        job = PoseJob(compute, background=self.config.async_pose_branch, device=actions.device)
        self._pending = self._current = PendingChunk(actions, job)
        self._returned = 0

    def advance(self) -> None:
        """One action of the current chunk was returned: its pose becomes ``current_pose``."""
        self._returned += 1

    def current_pose(self) -> Tensor | None:
        """(B, pose_dim) predicted pose of the frame of the last returned action (waits for its chunk).

        None before the first action since the last reset (or after a failed pose branch).
        """
        chunk, step = self._current, self._returned - 1
        if chunk is None or not 0 <= step < chunk.actions.shape[1]:
            return None
        return chunk.poses()[:, step]

    def predict_poses(
        self, context: Any, past_actions: Tensor, has_past: Tensor, generator: torch.Generator | None = None
    ) -> Tensor:
        """The pose branch: P = PoseHead(Cond_p(phi_p(A_prev), F_vis)) -> (B, H, pose_dim), normalised.

        A :class:`SampledPoses` context (uni_aux, mba_cascade) is the answer already.
        """
        if isinstance(context, SampledPoses):
            return context.poses
        cond = self.pose_condition(context, past_actions, has_past)
        return self.pose_head.sample(cond, generator=generator)

    def __getstate__(self) -> dict:
        # deepcopy / pickle (e.g. an EMA copy): never copy a job in flight, copy its outcome.
        self.settle()
        return super().__getstate__()

    def action_condition(self, context: Any, past_poses: Tensor, has_past: Tensor) -> Tensor:
        """Cond_a(phi_a(P_prev), F_vis). ``context`` is F_vis as the Cond takes it (add: (B, C); concat:
        :class:`~lerobot_ximitator.core.conditions.VisualTokens`); past_poses (B, N, pose_dim); has_past (B,)."""
        return self.cond.action(context, past_poses, has_past)

    def pose_condition(self, context: Any, past_actions: Tensor, has_past: Tensor) -> Tensor:
        """Cond_p(phi_p(A_prev), F_vis) -> the pose head's condition (B, pose_cond_dim)."""
        return self.cond.pose(context, past_actions, has_past)

    def conditions(
        self,
        context: Any,
        past_actions: Tensor,
        past_poses: Tensor,
        has_past: Tensor,
        *,
        pose_has_past: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Both branches' conditions: (action branch, pose branch (B, pose_cond_dim)).

        ``has_past`` (B,) is the action branch's flags, ``pose_has_past`` the pose branch's (default:
        the same), as :meth:`gate` gives them.
        """
        pose_has_past = has_past if pose_has_past is None else pose_has_past
        return self.action_condition(context, past_poses, has_past), self.pose_condition(
            context, past_actions, pose_has_past
        )

    def gate(self, has_past: Tensor, training: bool) -> tuple[Tensor, Tensor]:
        """(B,) has_past -> the flags each branch's Cond gets under ``interaction.mode``: (action, pose).

        A branch whose mode reads no past sees no past (F_vis alone); "hybrid" draws one coin per
        training batch (:meth:`~.modes.InteractionMode.gate`; call once per batch / chunk).
        """
        return self.mode.gate(has_past, training, self.config.hybrid_prob)

    def inference_gate(self, has_past: Tensor) -> tuple[Tensor, Tensor]:
        """:meth:`gate` at inference, where ``action_past_from_step`` may hold the action branch back
        (call right after :meth:`past`, whose history it reads)."""
        action_flags, pose_flags = self.gate(has_past, training=False)
        start, steps = self.config.action_past_from_step, self._history.num_steps
        if start is not None and steps is not None:
            action_flags = action_flags & (steps >= start)
        return action_flags, pose_flags

    def past(self, reference: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """The history's condition for a batch like ``reference`` (B, ...): (past_actions, past_poses, has_past).

        With ``past_pose_override`` set (the oracle of the pose diagnostics), the past poses are those
        (the past actions stay the policy's own).
        """
        past_actions, past_poses, has_past = (
            self.history.condition(  # history settles the pending chunk first
                reference.shape[0], self.action_dim, self.pose_dim, reference.device, reference.dtype
            )
        )
        if self.past_pose_override is not None:
            if self.past_pose_override.shape != past_poses.shape:
                raise ValueError(
                    f"past_pose_override must be (B, N, pose_dim) = {tuple(past_poses.shape)}, got "
                    f"{tuple(self.past_pose_override.shape)}"
                )
            past_poses = self.past_pose_override.to(past_poses)
        return past_actions, past_poses, has_past

    def augment(self, past_actions: Tensor, past_poses: Tensor) -> tuple[Tensor, Tensor]:
        """Condition-noise augmentation of ground-truth past chunks (training only).

        At inference the conditions are the policy's own, imperfect predictions; noise on the
        ground truth in training keeps the branches from trusting them blindly.
        """
        noisy_actions = past_actions + torch.randn_like(past_actions) * self.config.action_noise_std
        noisy_poses = past_poses + torch.randn_like(past_poses) * self.pose_noise_std.to(past_poses.dtype)
        return noisy_actions, noisy_poses

    def training_conditions(
        self,
        context: Any,
        past_actions: Tensor,
        past_poses: Tensor,
        has_past: Tensor,
        *,
        pose_has_past: Tensor | None = None,
    ) -> tuple[Tensor, Tensor]:
        """:meth:`conditions` on noise-augmented ground-truth past chunks."""
        past_actions, past_poses = self.augment(past_actions, past_poses)
        return self.conditions(context, past_actions, past_poses, has_past, pose_has_past=pose_has_past)

    def joint_loss(self, loss_action: Tensor, loss_pose: Tensor) -> Tensor:
        """L = L_action + lambda * L_pose, per sample (B,)."""
        return loss_action + self.config.pose_loss_weight * loss_pose
