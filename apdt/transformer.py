"""A small causal transformer, shared by DT and APDT (nanoGPT-style: pre-LayerNorm blocks, no framework).

Input: a sequence of already-embedded tokens (B, L, d). Output: the same shape. Position is the
caller's business (the decision transformers add a timestep embedding to every token of a slot).
`padding` marks tokens that do not exist (a context shorter than the window): they are never attended
to, and the caller leaves them out of its loss.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class TransformerConfig:
    d_model: int = 64
    """Width of every token."""
    layers: int = 2
    """Transformer blocks."""
    heads: int = 1
    """Attention heads per block."""
    dropout: float = 0.1
    """Dropout on attention weights and residual branches (training only)."""
    max_tokens: int = 128
    """Longest sequence the causal mask is built for."""


class CausalSelfAttention(nn.Module):
    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        if config.d_model % config.heads:
            raise ValueError(f"transformer.d_model={config.d_model}: must be divisible by "
                             f"heads={config.heads}")
        self.heads = config.heads
        self.qkv = nn.Linear(config.d_model, 3 * config.d_model)
        self.proj = nn.Linear(config.d_model, config.d_model)
        self.dropout = config.dropout

    def forward(self, x: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
        """x (B, L, d); allowed (B, 1, L, L): which keys each query attends to (`attention_mask`)."""
        b, length, d = x.shape
        q, k, v = self.qkv(x).split(d, dim=2)
        shape = (b, length, self.heads, d // self.heads)
        q, k, v = (t.view(shape).transpose(1, 2) for t in (q, k, v))  # (B, H, L, d_h)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=allowed,
                                             dropout_p=self.dropout if self.training else 0.0)
        return self.proj(out.transpose(1, 2).reshape(b, length, d))


class Block(nn.Module):
    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.ln1 = nn.LayerNorm(config.d_model)
        self.attn = CausalSelfAttention(config)
        self.ln2 = nn.LayerNorm(config.d_model)
        self.mlp = nn.Sequential(nn.Linear(config.d_model, 4 * config.d_model), nn.GELU(),
                                 nn.Linear(4 * config.d_model, config.d_model))
        self.drop = nn.Dropout(config.dropout)

    def forward(self, x: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
        x = x + self.drop(self.attn(self.ln1(x), allowed))
        return x + self.drop(self.mlp(self.ln2(x)))


class CausalTransformer(nn.Module):
    """Token i sees tokens 0..i only (and never a padded one)."""

    def __init__(self, config: TransformerConfig) -> None:
        super().__init__()
        self.config = config
        self.drop = nn.Dropout(config.dropout)
        self.blocks = nn.ModuleList(Block(config) for _ in range(config.layers))
        self.ln_f = nn.LayerNorm(config.d_model)
        causal = torch.tril(torch.ones(config.max_tokens, config.max_tokens, dtype=torch.bool))
        self.register_buffer("causal", causal, persistent=False)

    def forward(self, tokens: torch.Tensor, padding: torch.Tensor | None = None) -> torch.Tensor:
        if tokens.shape[1] > self.config.max_tokens:
            raise ValueError(f"sequence of {tokens.shape[1]} tokens exceeds "
                             f"max_tokens={self.config.max_tokens}")
        x = self.drop(tokens)
        allowed = self.attention_mask(tokens.shape[0], tokens.shape[1], padding)  # once for every block
        for block in self.blocks:
            x = block(x, allowed)
        return self.ln_f(x)

    def attention_mask(self, batch: int, length: int, padding: torch.Tensor | None) -> torch.Tensor:
        """(B, 1, L, L): causal, and padded keys get no weight; a padded query still sees itself."""
        allowed = self.causal[:length, :length].expand(batch, 1, length, length)
        if padding is None:
            return allowed
        return allowed & ~padding[:, None, None, :] | torch.eye(length, dtype=torch.bool)

    def flops_per_token(self, length: int) -> int:
        """Forward multiply-adds x 2 per token: the weights, plus attention over `length` tokens."""
        d = self.config.d_model
        weights = self.config.layers * (3 * d * d + d * d + 8 * d * d)
        attention = self.config.layers * 2 * length * d
        return 2 * (weights + attention)
