"""RISE (Wang et al. 2024) as a LeRobot policy: sparse 3-D encoder, transformer readout, diffusion head.

    point cloud (B, 1, P, C) --voxelise, sparse ResNet14--> tokens (B, T, d), positions, padding mask
    tokens --transformer encoder (positions on q, k)--> memory (B, T, d)
    memory --decoder, query = learned readout embedding--> readout (B, d)    = F_vis
    readout --FiLM--> conditional 1-d UNet --DDIM--> actions (B, H, action_dim)

:meth:`RISEPolicy.encode` returns the readout together with the decoder over the same memory
(:class:`~lerobot_ximitator.core.conditions.Readouts`): X-RISE reads the memory out with other
queries. The inference loop, the loss and the checks are :class:`PointCloudDiffusionPolicy`'s.
"""

from __future__ import annotations

from types import SimpleNamespace

import torch
from lerobot.policies.act.modeling_act import ACTEncoder
from torch import Tensor, nn

from lerobot_ximitator.core.conditions import Readouts
from lerobot_ximitator.encoders.sparse import SparseEncoder
from lerobot_ximitator.features import POINT_CLOUD
from lerobot_ximitator.policies.point_cloud_diffusion import PointCloudDiffusionPolicy
from lerobot_ximitator.policies.rise.configuration_rise import RISEConfig


class ReadoutDecoderLayer(nn.Module):
    """A DETR decoder layer (post-norm) whose input tokens are zero and whose queries are ``query_pos``.

    Self-attention over the queries, cross-attention to the memory (positions added to the keys,
    padding slots masked out, values without positions), feed-forward; each with residual + LayerNorm.
    """

    def __init__(self, d_model: int, n_heads: int, dim_feedforward: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d_model, n_heads, dropout=dropout, batch_first=True)
        self.feed_forward = nn.Sequential(
            nn.Linear(d_model, dim_feedforward),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(dim_feedforward, d_model),
        )
        self.norms = nn.ModuleList(nn.LayerNorm(d_model) for _ in range(3))
        self.dropouts = nn.ModuleList(nn.Dropout(dropout) for _ in range(3))

    def forward(
        self, x: Tensor, query_pos: Tensor, memory: Tensor, pos: Tensor, padding_mask: Tensor
    ) -> Tensor:
        """x, query_pos (B, Q, d); memory, pos (B, T, d); padding_mask (B, T) bool (True = pad) -> (B, Q, d)."""
        q = x + query_pos
        x = self.norms[0](x + self.dropouts[0](self.self_attn(q, q, x, need_weights=False)[0]))
        attended = self.cross_attn(
            x + query_pos, memory + pos, memory, key_padding_mask=padding_mask, need_weights=False
        )[0]
        x = self.norms[1](x + self.dropouts[1](attended))
        return self.norms[2](x + self.dropouts[2](self.feed_forward(x)))


class ReadoutTransformer(nn.Module):
    """RISE's DETR-style transformer: an encoder over the point tokens, a decoder that reads them out.

    The encoder is LeRobot's ACT encoder (post-norm DETR layers, positions added to queries and keys,
    no final LayerNorm); the decoder is :class:`ReadoutDecoderLayer` s plus a final LayerNorm. Every
    weight matrix starts Xavier-uniform (DETR, RISE).
    """

    def __init__(
        self, d_model: int, n_heads: int, n_encoder_layers: int, n_decoder_layers: int, dim_feedforward: int,
        dropout: float,
    ):  # fmt: skip
        super().__init__()
        # ACTEncoder reads its sizes from an ACTConfig; give it exactly the fields it reads.
        encoder_cfg = SimpleNamespace(
            n_encoder_layers=n_encoder_layers,
            n_vae_encoder_layers=0,
            dim_model=d_model,
            n_heads=n_heads,
            dim_feedforward=dim_feedforward,
            dropout=dropout,
            feedforward_activation="relu",
            pre_norm=False,
        )
        self.encoder = ACTEncoder(encoder_cfg)
        self.decoder_layers = nn.ModuleList(
            ReadoutDecoderLayer(d_model, n_heads, dim_feedforward, dropout) for _ in range(n_decoder_layers)
        )
        self.decoder_norm = nn.LayerNorm(d_model)
        for p in self.parameters():
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

    def encode(self, tokens: Tensor, pos: Tensor, padding_mask: Tensor) -> Tensor:
        """tokens, pos (B, T, d), padding_mask (B, T) -> memory (B, T, d)."""
        memory = self.encoder(
            tokens.transpose(0, 1), pos_embed=pos.transpose(0, 1), key_padding_mask=padding_mask
        )
        return memory.transpose(0, 1)

    def decode(self, memory: Tensor, pos: Tensor, padding_mask: Tensor, query: Tensor) -> Tensor:
        """Read the memory (B, T, d) out with one query per row, (B, d) -> (B, d)."""
        query_pos = query.unsqueeze(1)
        x = torch.zeros_like(query_pos)
        for layer in self.decoder_layers:
            x = layer(x, query_pos, memory, pos, padding_mask)
        return self.decoder_norm(x).squeeze(1)


def check_point_clouds(points: Tensor) -> None:
    """Raise a ValueError naming the rows of a (B, P, C) batch that have no point to voxelise.

    An env whose crop keeps no point returns P rows of zeros (:class:`~lerobot_ximitator.observation.builder.MujocoObservationBuilder`), which
    would voxelise to one voxel at the origin and act on nothing: refused here.
    """
    if points.shape[1] == 0:
        raise ValueError(f"'{POINT_CLOUD}' has no points (shape {tuple(points.shape)})")
    empty = (points[..., :3] == 0).all(dim=-1).all(dim=-1).nonzero().flatten().tolist()
    if empty:
        raise ValueError(
            f"'{POINT_CLOUD}' rows {empty} are empty (every point at the origin: the observation's crop kept no "
            "point). Check the camera and the crop box of the env / recording (--env.obs.crop_min, --env.obs.crop_max)."
        )


class RISEPolicy(PointCloudDiffusionPolicy):
    config_class = RISEConfig
    name = "rise"

    def __init__(self, config: RISEConfig, **kwargs):
        super().__init__(config, **kwargs)
        self.encoder = SparseEncoder(
            in_channels=config.point_channels,
            voxel_size=config.voxel_size,
            widths=tuple(config.encoder_widths),
            layers=(1,) * len(config.encoder_widths),  # one BasicBlock per stage: ResNet14 at 4 stages
            out_dim=config.dim_model,
            max_tokens=config.max_tokens,
            voxel_reduce=config.voxel_reduce,
            truncation=config.token_truncation,
        )
        self.transformer = ReadoutTransformer(
            config.dim_model,
            config.n_heads,
            config.n_encoder_layers,
            config.n_decoder_layers,
            config.dim_feedforward,
            config.dropout,
        )
        self.readout_embed = nn.Embedding(1, config.dim_model)
        self._build_action_head(config.dim_model)
        self.reset()

    def encode(self, obs: dict[str, Tensor]) -> Readouts:
        """(B, 1, P, C) points -> the base readout (B, d) and the decoder over the same memory."""
        points = obs[POINT_CLOUD][:, -1, :, : self.config.point_channels]
        check_point_clouds(points)
        tokens, pos, padding_mask = self.encoder(points)
        memory = self.transformer.encode(tokens, pos, padding_mask)

        def decode(query: Tensor) -> Tensor:
            return self.transformer.decode(memory, pos, padding_mask, query)

        query = self.readout_embed.weight.expand(points.shape[0], -1)
        return Readouts(base=decode(query), decode=decode, query=query)

    def base_condition(self, f_vis: Readouts) -> Tensor:
        """RISE's action condition: the readout of its learned query (B, d)."""
        return f_vis.base
