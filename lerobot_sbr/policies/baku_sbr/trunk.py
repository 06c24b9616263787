"""The causal GPT trunk of the ``baku_sbr`` policy."""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn


class CausalSelfAttentionBlock(nn.Module):
    """A pre-norm GPT block: causal multi-head self-attention and a GELU feed-forward, with residuals."""

    def __init__(self, dim: int, n_heads: int, dim_feedforward: int, dropout: float):
        super().__init__()
        self.n_heads = n_heads
        self.dropout = dropout
        self.ln1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)
        self.ln2 = nn.LayerNorm(dim)
        self.fc1 = nn.Linear(dim, dim_feedforward)
        self.fc2 = nn.Linear(dim_feedforward, dim)

    def forward(self, x: Tensor) -> Tensor:
        b, length, dim = x.shape
        p = self.dropout if self.training else 0.0
        # Functional calls (not submodule calls): the block is overhead-bound at inference on CPU.
        h = F.layer_norm(x, (dim,), self.ln1.weight, self.ln1.bias, self.ln1.eps)
        q, k, v = F.linear(h, self.qkv.weight, self.qkv.bias).view(b, length, 3, self.n_heads, -1).unbind(2)
        attn = F.scaled_dot_product_attention(
            q.transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2), is_causal=True, dropout_p=p
        )
        h = F.linear(attn.transpose(1, 2).reshape(b, length, dim), self.out.weight, self.out.bias)
        x = x + (F.dropout(h, p, training=True) if p > 0 else h)
        h = F.layer_norm(x, (dim,), self.ln2.weight, self.ln2.bias, self.ln2.eps)
        h = F.linear(F.gelu(F.linear(h, self.fc1.weight, self.fc1.bias)), self.fc2.weight, self.fc2.bias)
        return x + (F.dropout(h, p, training=True) if p > 0 else h)


class GPTTrunk(nn.Module):
    """A causal transformer over a token sequence with learned positional embeddings."""

    def __init__(
        self, dim: int, n_layers: int, n_heads: int, dim_feedforward: int, dropout: float, max_len: int
    ):
        super().__init__()
        self.pos_emb = nn.Parameter(torch.zeros(1, max_len, dim))
        self.drop = nn.Dropout(dropout)
        self.blocks = nn.ModuleList(
            CausalSelfAttentionBlock(dim, n_heads, dim_feedforward, dropout) for _ in range(n_layers)
        )
        self.ln_f = nn.LayerNorm(dim)
        nn.init.normal_(self.pos_emb, std=0.02)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.normal_(module.weight, std=0.02)
                nn.init.zeros_(module.bias)

    def forward(self, tokens: Tensor) -> Tensor:
        """``(B, L, dim)`` -> ``(B, L, dim)``; position ``i`` attends to positions ``<= i``."""
        x = self.drop(tokens + self.pos_emb[:, : tokens.shape[1]])
        for block in self.blocks:
            x = block(x)
        return self.ln_f(x)
