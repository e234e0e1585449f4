"""The paper's phi and Cond: how a projected past chunk enters a base policy (paper, section 3.2).

    A_t = F_a( Cond_a( phi_a(P_prev), F_vis_t ) )     # actions conditioned on past poses
    P_t = F_p( Cond_p( phi_p(A_prev), F_vis_t ) )     # poses conditioned on past actions

The X- policies differ only here, so each variant is one class with the same two methods,
``action(context, past_poses, has_past)`` and ``pose(context, past_actions, has_past)``, chosen by
``interaction.fusion``:

========  ========  ===================================================  =======================
fusion    used by   what it does                                         no-past rows
========  ========  ===================================================  =======================
add       X-DP3     F_vis + phi(chunk), phi an MLP on the flattened      F_vis alone
                    chunk (:class:`AddCond`)
concat    X-ACT     per-step tokens -> self-attention -> cross-attention  the base policy's
                    to the visual tokens; the action side returns the     sequence without the
                    pose tokens for the base's encoder sequence, the      tokens; pose side:
                    pose side pools (:class:`ConcatCond`)                 pooled F_vis alone
readout   X-RISE    MLP(flattened chunk) is the readout query of the      the base readout
                    base's transformer decoder over the shared encoder
                    memory; that readout alone is the condition, no
                    addition of F_vis (:class:`ReadoutCond`)
========  ========  ===================================================  =======================

Every ``pose(...)`` returns a (B, pose_cond_dim) vector: the global condition of the shared pose
head. What ``action(...)`` returns is the base policy's business (a vector to use as its global
condition, or tokens to put into its transformer).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn


def _gate(feature: Tensor, has_past: Tensor) -> Tensor:
    """(B, C) feature zeroed on rows without a past."""
    return feature * has_past.to(feature.dtype).unsqueeze(-1)


# --------------------------------------------------------------------------------------------
# add (X-DP3)
# --------------------------------------------------------------------------------------------


class MLPProjector(nn.Module):
    """phi: an MLP on the flattened chunk. (B, N, D) -> (B, out_dim).

    ``activation`` between the layers: Mish (X-DP3, as DP3's MLPs) or ReLU (X-RISE's projectors).
    """

    def __init__(
        self,
        n_steps: int,
        step_dim: int,
        out_dim: int,
        hidden_dim: int,
        num_layers: int,
        activation: type[nn.Module] = nn.Mish,
    ):
        super().__init__()
        dims = [n_steps * step_dim] + [hidden_dim] * (num_layers - 1) + [out_dim]
        layers: list[nn.Module] = []
        for i in range(num_layers):
            layers.append(nn.Linear(dims[i], dims[i + 1]))
            if i < num_layers - 1:
                layers.append(activation())
        self.net = nn.Sequential(*layers)

    def forward(self, chunk: Tensor) -> Tensor:
        return self.net(chunk.flatten(start_dim=1))


class AddFusion(nn.Module):
    """Cond by element-wise addition: F_vis + phi(chunk) where a past exists, F_vis alone elsewhere."""

    def forward(self, f_vis: Tensor, cond_feature: Tensor, has_past: Tensor) -> Tensor:
        """f_vis, cond_feature: (B, C); has_past: (B,) bool -> (B, C)."""
        return f_vis + _gate(cond_feature, has_past)


class AddCond(nn.Module):
    """X-DP3's Cond: both branches get F_vis + MLP(past chunk). Context = F_vis (B, C).

    Args:
        n_steps: N. action_dim, pose_dim: sizes of one step of each chunk.
        feature_dim: C, the size of F_vis (and of both conditions).
        hidden_dim, num_layers: phi's MLP.
    """

    def __init__(
        self, n_steps: int, action_dim: int, pose_dim: int, feature_dim: int, hidden_dim: int, num_layers: int
    ):
        super().__init__()
        self.phi_a = MLPProjector(n_steps, pose_dim, feature_dim, hidden_dim, num_layers)  # past poses ->
        self.phi_p = MLPProjector(n_steps, action_dim, feature_dim, hidden_dim, num_layers)  # past actions ->
        self.fuse = AddFusion()
        self.pose_cond_dim = feature_dim

    default_num_layers = 3
    """phi's Linear layers when ``interaction.projector_num_layers`` is None (the paper's X-DP3: 3)."""

    @classmethod
    def from_config(
        cls, config: Any, action_dim: int, pose_dim: int, feature_dim: int, **_base: Any
    ) -> AddCond:
        """From an InteractionConfig; F_vis is a (B, feature_dim) vector."""
        n, hidden = config.n_cond_steps, config.projector_hidden_dim
        layers = config.projector_num_layers or cls.default_num_layers
        return cls(n, action_dim, pose_dim, feature_dim, hidden, layers)

    def action(self, f_vis: Tensor, past_poses: Tensor, has_past: Tensor) -> Tensor:
        """f_vis (B, C), past_poses (B, N, pose_dim), has_past (B,) -> the action head's condition (B, C)."""
        return self.fuse(f_vis, self.phi_a(past_poses), has_past)

    def pose(self, f_vis: Tensor, past_actions: Tensor, has_past: Tensor) -> Tensor:
        """f_vis (B, C), past_actions (B, N, action_dim), has_past (B,) -> the pose head's condition (B, C)."""
        return self.fuse(f_vis, self.phi_p(past_actions), has_past)


# --------------------------------------------------------------------------------------------
# concat (X-ACT)
# --------------------------------------------------------------------------------------------


@dataclass
class VisualTokens:
    """The base policy's visual tokens F_vis, the context of :class:`ConcatCond`.

    tokens: (B, S, d) e.g. ACT's projected ResNet feature-map cells of every camera.
    pos: (B or 1, S, d) their positional embeddings (added to attention keys, not values).
    """

    tokens: Tensor
    pos: Tensor

    def rows(self, index: Tensor) -> VisualTokens:
        """The tokens of the selected batch rows (a bool mask or indices)."""
        pos = self.pos if self.pos.shape[0] == 1 else self.pos[index]
        return VisualTokens(self.tokens[index], pos)

    def pooled(self) -> Tensor:
        """(B, d): the mean over the sequence ("reduced along the sequence dimension")."""
        return self.tokens.mean(dim=1)


class CrossAttentionLayer(nn.Module):
    """Post-norm cross-attention + feed-forward: queries attend to a context (DETR/ACT decoder style).

    Positional embeddings are added to queries and keys, not to values.
    """

    def __init__(self, d_model: int, n_heads: int, dim_feedforward: int, dropout: float):
        super().__init__()
        self.attention = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.feed_forward = nn.Sequential(
            nn.Linear(d_model, dim_feedforward),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(dim_feedforward, d_model),
        )
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)

    def forward(self, x: Tensor, query_pos: Tensor, context: VisualTokens) -> Tensor:
        """x (B, N, d), query_pos (1, N, d), context tokens (B, S, d) -> (B, N, d)."""
        attended = self.attention(
            x + query_pos, context.tokens + context.pos, context.tokens, need_weights=False
        )[0]
        x = self.norm1(x + self.dropout1(attended))
        return self.norm2(x + self.dropout2(self.feed_forward(x)))


class ChunkTokenEncoder(nn.Module):
    """phi of token fusion: a past chunk -> N visually enhanced tokens.

    (B, N, D) chunk -> Linear per step + learned step embedding -> self-attention over the N tokens
    (temporal dependencies) -> cross-attention with these tokens as queries and the visual tokens
    as keys/values -> (B, N, d).
    """

    def __init__(
        self,
        n_steps: int,
        step_dim: int,
        d_model: int,
        n_heads: int,
        dim_feedforward: int,
        dropout: float,
        n_self_attention_layers: int,
        n_cross_attention_layers: int,
    ):
        super().__init__()
        self.input_proj = nn.Linear(step_dim, d_model)
        self.step_embed = nn.Embedding(n_steps, d_model)
        self.self_attention = nn.ModuleList(
            nn.TransformerEncoderLayer(d_model, n_heads, dim_feedforward, dropout, batch_first=True)
            for _ in range(n_self_attention_layers)
        )
        self.cross_attention = nn.ModuleList(
            CrossAttentionLayer(d_model, n_heads, dim_feedforward, dropout)
            for _ in range(n_cross_attention_layers)
        )

    def forward(self, chunk: Tensor, context: VisualTokens) -> Tensor:
        """chunk (B, N, D), context (B, S, d) -> tokens (B, N, d)."""
        step_pos = self.step_embed.weight.unsqueeze(0)  # (1, N, d)
        x = self.input_proj(chunk) + step_pos
        for layer in self.self_attention:
            x = layer(x)
        for layer in self.cross_attention:
            x = layer(x, step_pos, context)
        return x


class ConcatCond(nn.Module):
    """X-ACT's Cond. Context = the visual tokens F_vis (:class:`VisualTokens`).

    * action side: F_pose = phi_a(P_prev) (B, N, d), tokens the base policy concatenates to its
      transformer's input next to F_vis. Rows without a past must not see them: the base leaves
      them out of those rows' sequences (this class cannot, it only makes the tokens).
    * pose side: mean(F_vis) + mean(F_act) with F_act = phi_p(A_prev), F_vis alone without a past.
    """

    def __init__(
        self,
        n_steps: int,
        action_dim: int,
        pose_dim: int,
        d_model: int,
        n_heads: int,
        dim_feedforward: int,
        dropout: float,
        n_self_attention_layers: int = 1,
        n_cross_attention_layers: int = 1,
    ):
        super().__init__()
        sizes = (
            d_model,
            n_heads,
            dim_feedforward,
            dropout,
            n_self_attention_layers,
            n_cross_attention_layers,
        )
        self.phi_a = ChunkTokenEncoder(n_steps, pose_dim, *sizes)  # past poses -> F_pose
        self.phi_p = ChunkTokenEncoder(n_steps, action_dim, *sizes)  # past actions -> F_act
        self.pose_cond_dim = d_model

    @classmethod
    def from_config(
        cls, config: Any, action_dim: int, pose_dim: int, feature_dim: int, *, n_heads: int | None = None,
        dropout: float = 0.0,
    ) -> ConcatCond:  # fmt: skip
        """From an InteractionConfig; feature_dim is the base transformer's d_model, n_heads and dropout its own."""
        if n_heads is None:
            raise ValueError("fusion 'concat' needs the base transformer's n_heads")
        return cls(
            config.n_cond_steps,
            action_dim,
            pose_dim,
            feature_dim,
            n_heads,
            config.condition_dim_feedforward or feature_dim,
            dropout,
            config.condition_self_attention_layers,
            config.condition_cross_attention_layers,
        )

    def action(self, context: VisualTokens, past_poses: Tensor, has_past: Tensor) -> Tensor:
        """-> F_pose (B, N, d) for every row; only the rows where ``has_past`` may use them."""
        return self.phi_a(past_poses, context)

    def pose(self, context: VisualTokens, past_actions: Tensor, has_past: Tensor) -> Tensor:
        """-> (B, d): pooled F_vis + pooled F_act where a past exists, pooled F_vis elsewhere."""
        f_act = self.phi_p(past_actions, context).mean(dim=1)
        return context.pooled() + _gate(f_act, has_past)


# --------------------------------------------------------------------------------------------
# readout (X-RISE)
# --------------------------------------------------------------------------------------------


@dataclass
class Readouts:
    """F_vis as X-RISE's Cond takes it: the base policy's readout, and the same readout for other queries.

    base: (B, d) the base policy's own readout (its learned query over the encoder memory).
    decode: (B, d) queries -> (B, d) readouts of the base's transformer decoder over the SAME encoder
        memory (computed once per observation; the base supplies this function).
    query: (B, d) the base's learned query itself (``readout_query`` "residual" / "rescaled" use it).
    """

    base: Tensor
    decode: Callable[[Tensor], Tensor]
    query: Tensor | None = None


def _rescaled(phi: Tensor, learned: Tensor) -> Tensor:
    return phi * (learned.norm(dim=-1, keepdim=True) / phi.norm(dim=-1, keepdim=True).clamp_min(1e-6))


READOUT_QUERIES: dict[str, Callable[[Tensor, Tensor], Tensor]] = {
    "replace": lambda phi, learned: phi,
    "residual": lambda phi, learned: learned + phi,
    "rescaled": _rescaled,
}
"""``interaction.readout_query``: (phi(chunk) (B, d), the learned base query (B, d)) -> the decoder query."""


class ReadoutCond(nn.Module):
    """X-RISE's Cond: the projected past chunk replaces the base's readout query. Context = :class:`Readouts`.

    phi_a(P_prev) and phi_p(A_prev) are (B, d) queries; each branch's condition is the decoder's
    readout for its query, on its own ("sufficiently informative without further concatenating",
    paper section 3.3). Rows without a past get the base readout.

    Args:
        n_steps: N. action_dim, pose_dim: sizes of one step of each chunk.
        d_model: the base transformer's width (query and readout size).
        hidden_dim, num_layers: phi's MLP (the authors' X-RISE: one hidden layer of 256, ReLU).
        query: how phi's output becomes the query (:data:`READOUT_QUERIES`; "replace" as the authors).
    """

    def __init__(
        self,
        n_steps: int,
        action_dim: int,
        pose_dim: int,
        d_model: int,
        hidden_dim: int,
        num_layers: int,
        query: str = "replace",
    ):
        super().__init__()
        if query not in READOUT_QUERIES:
            raise ValueError(f"readout query must be one of {list(READOUT_QUERIES)}, got {query!r}")
        self.query = query
        self.phi_a = MLPProjector(
            n_steps, pose_dim, d_model, hidden_dim, num_layers, nn.ReLU
        )  # past poses ->
        self.phi_p = MLPProjector(
            n_steps, action_dim, d_model, hidden_dim, num_layers, nn.ReLU
        )  # past actions ->
        self.pose_cond_dim = d_model

    default_num_layers = 2
    """phi's Linear layers when ``interaction.projector_num_layers`` is None (the authors' X-RISE: 2)."""

    @classmethod
    def from_config(
        cls, config: Any, action_dim: int, pose_dim: int, feature_dim: int, **_base: Any
    ) -> ReadoutCond:
        """From an InteractionConfig; feature_dim is the base transformer's d_model."""
        n, hidden = config.n_cond_steps, config.projector_hidden_dim
        layers = config.projector_num_layers or cls.default_num_layers
        return cls(n, action_dim, pose_dim, feature_dim, hidden, layers, config.readout_query)

    def _readout(self, context: Readouts, phi: Tensor, has_past: Tensor) -> Tensor:
        if not bool(has_past.any()):
            return context.base
        if self.query != "replace":
            if context.query is None:
                raise ValueError(
                    f"readout_query={self.query!r} needs the base's learned query (Readouts.query)"
                )
            phi = READOUT_QUERIES[self.query](phi, context.query)
        return torch.where(has_past.unsqueeze(-1), context.decode(phi), context.base)

    def action(self, context: Readouts, past_poses: Tensor, has_past: Tensor) -> Tensor:
        """past_poses (B, N, pose_dim), has_past (B,) -> the action head's condition (B, d)."""
        return self._readout(context, self.phi_a(past_poses), has_past)

    def pose(self, context: Readouts, past_actions: Tensor, has_past: Tensor) -> Tensor:
        """past_actions (B, N, action_dim), has_past (B,) -> the pose head's condition (B, d)."""
        return self._readout(context, self.phi_p(past_actions), has_past)


# --------------------------------------------------------------------------------------------
# cascade (the MBA ablation: pose -> action within one step)
# --------------------------------------------------------------------------------------------


class CascadeCond(nn.Module):
    """MBA's one-way, within-step condition: the action head's condition from the base condition and
    the pose chunk the pose head predicted in the same step (``interaction.mode=mba_cascade``).

    ``Linear(C + H * pose_dim -> hidden) - ReLU - Linear(hidden -> C)`` on the concatenation (MBA's
    ``fob``, with hidden = C). (B, C) base condition, (B, H, pose_dim) poses -> (B, C).
    """

    def __init__(self, cond_dim: int, horizon: int, pose_dim: int, hidden_dim: int | None = None):
        super().__init__()
        hidden = hidden_dim or cond_dim
        self.net = nn.Sequential(
            nn.Linear(cond_dim + horizon * pose_dim, hidden), nn.ReLU(), nn.Linear(hidden, cond_dim)
        )

    def forward(self, base: Tensor, poses: Tensor) -> Tensor:
        return self.net(torch.cat([base, poses.flatten(start_dim=1)], dim=-1))


CONDS: dict[str, type[AddCond] | type[ConcatCond] | type[ReadoutCond]] = {
    "add": AddCond,
    "concat": ConcatCond,
    "readout": ReadoutCond,
}
"""``interaction.fusion`` -> the Cond class (built with its ``from_config``)."""
