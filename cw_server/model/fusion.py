"""Visual-tactile fusion: (visual latent v, tactile latent t) -> one fused latent.

All four mechanisms return a vector of the concatenation's width, [v-block, t-block],
so the paper's fusion ablation compares mechanisms at equal capacity; Dim.-Match then
projects whichever fused latent back to `latent_dim`. Only late concatenation leaves the
v-block equal to the visual encoder's latent (`preserves_visual`), which is what a
visual-only planning cost (Vis.-Cost) slices out.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from .config import ConfigError, ModelConfig

TOKENS_PER_LATENT = 8  # cross-attention cuts each latent_dim block into this many tokens
ATTENTION_HEADS = 4


class ConcatFusion(nn.Module):
    """Late concatenation (paper default): no parameters, both modalities kept intact."""

    preserves_visual = True

    def forward(self, visual: Tensor, tactile: Tensor) -> Tensor:
        return torch.cat([visual, tactile], dim=-1)


class CrossAttentionFusion(nn.Module):
    """Bidirectional cross-attention between visual and tactile tokens.

    Each latent_dim block is cut into TOKENS_PER_LATENT tokens with learned position
    embeddings; visual tokens attend to tactile ones and vice versa, each with a residual
    connection and a per-token LayerNorm.
    """

    preserves_visual = False

    def __init__(self, visual_dim: int, tactile_dim: int, latent_dim: int) -> None:
        super().__init__()
        if latent_dim % TOKENS_PER_LATENT:
            raise ConfigError(f"cross_attention needs latent_dim divisible by {TOKENS_PER_LATENT}")
        self.token_dim = latent_dim // TOKENS_PER_LATENT
        heads = ATTENTION_HEADS if self.token_dim % ATTENTION_HEADS == 0 else 1
        self.visual_position = nn.Parameter(torch.zeros(visual_dim // self.token_dim, self.token_dim))
        self.tactile_position = nn.Parameter(torch.zeros(tactile_dim // self.token_dim, self.token_dim))
        nn.init.normal_(self.visual_position, std=0.02)
        nn.init.normal_(self.tactile_position, std=0.02)
        self.visual_from_tactile = nn.MultiheadAttention(self.token_dim, heads, batch_first=True)
        self.tactile_from_visual = nn.MultiheadAttention(self.token_dim, heads, batch_first=True)
        self.visual_norm = nn.LayerNorm(self.token_dim)
        self.tactile_norm = nn.LayerNorm(self.token_dim)

    def forward(self, visual: Tensor, tactile: Tensor) -> Tensor:
        v = visual.unflatten(-1, (-1, self.token_dim))
        t = tactile.unflatten(-1, (-1, self.token_dim))
        v_key, t_key = v + self.visual_position, t + self.tactile_position
        v_new = self.visual_norm(v + self.visual_from_tactile(v_key, t_key, t, need_weights=False)[0])
        t_new = self.tactile_norm(t + self.tactile_from_visual(t_key, v_key, v, need_weights=False)[0])
        return torch.cat([v_new.flatten(-2), t_new.flatten(-2)], dim=-1)


class GatedFusion(nn.Module):
    """Modality gates: each block is scaled element-wise by a sigmoid of both latents."""

    preserves_visual = False

    def __init__(self, visual_dim: int, tactile_dim: int) -> None:
        super().__init__()
        self.visual_gate = nn.Linear(visual_dim + tactile_dim, visual_dim)
        self.tactile_gate = nn.Linear(visual_dim + tactile_dim, tactile_dim)

    def forward(self, visual: Tensor, tactile: Tensor) -> Tensor:
        both = torch.cat([visual, tactile], dim=-1)
        return torch.cat([torch.sigmoid(self.visual_gate(both)) * visual,
                          torch.sigmoid(self.tactile_gate(both)) * tactile], dim=-1)


class FiLMFusion(nn.Module):
    """FiLM: touch modulates the visual latent, v' = (1 + gamma(t)) * v + beta(t).

    gamma and beta start at zero, so training starts from late concatenation.
    """

    preserves_visual = False

    def __init__(self, visual_dim: int, tactile_dim: int) -> None:
        super().__init__()
        self.modulation = nn.Linear(tactile_dim, 2 * visual_dim)
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)

    def forward(self, visual: Tensor, tactile: Tensor) -> Tensor:
        gamma, beta = self.modulation(tactile).chunk(2, dim=-1)
        return torch.cat([(1 + gamma) * visual + beta, tactile], dim=-1)


class DimMatch(nn.Module):
    """Dim.-Match: project the fused latent back to latent_dim (linear + LayerNorm)."""

    def __init__(self, fused_dim: int, latent_dim: int) -> None:
        super().__init__()
        self.project = nn.Linear(fused_dim, latent_dim)
        self.norm = nn.LayerNorm(latent_dim)

    def forward(self, fused: Tensor) -> Tensor:
        return self.norm(self.project(fused))


FUSION_BUILDERS = {
    "concat": lambda config, visual_dim, tactile_dim: ConcatFusion(),
    "cross_attention": lambda config, visual_dim, tactile_dim: CrossAttentionFusion(
        visual_dim, tactile_dim, config.latent_dim),
    "gating": lambda config, visual_dim, tactile_dim: GatedFusion(visual_dim, tactile_dim),
    "film": lambda config, visual_dim, tactile_dim: FiLMFusion(visual_dim, tactile_dim),
}


def build_fusion(config: ModelConfig, visual_dim: int, tactile_dim: int) -> nn.Module:
    """The fusion module config.fusion names (one of config.FUSIONS)."""
    return FUSION_BUILDERS[config.fusion](config, visual_dim, tactile_dim)
