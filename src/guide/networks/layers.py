"""Building blocks of the GUIDE networks: MLPs, fused attention blocks, grouped (per-critic) layers.

Everything is batch-first and free of Python control flow on data, so the actor parts export to
ONNX with ``torch.onnx.export(..., dynamo=False)``. Attention uses the fused
``torch.nn.functional.scaled_dot_product_attention``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, out_act: bool = False) -> nn.Sequential:
    """Linear-ELU stack ``in_dim -> hidden... -> out_dim`` (an ELU after the last layer iff
    ``out_act``)."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ELU()]
        d = h
    layers.append(nn.Linear(d, out_dim))
    if out_act:
        layers.append(nn.ELU())
    return nn.Sequential(*layers)


class AttentionBlock(nn.Module):
    """Pre-norm transformer block: ``x + MHA(LN(x))`` then ``x + FFN(LN(x))``.

    With ``last_only=True`` only the last token is used as a query (and returned): the block's
    output for one summary token at ``1/L`` of the query cost, used where only the final token
    is consumed downstream (``z_h``, the joint proprio token).
    """

    def __init__(self, dim: int, heads: int, ffn_mult: int, last_only: bool = False) -> None:
        super().__init__()
        self.dim, self.heads, self.last_only = dim, heads, last_only
        self.norm1 = nn.LayerNorm(dim)
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(
            nn.Linear(dim, ffn_mult * dim), nn.GELU(), nn.Linear(ffn_mult * dim, dim)
        )

    def forward(self, x: torch.Tensor, x_last: torch.Tensor | None = None) -> torch.Tensor:
        """x: (B, L, dim) -> (B, L, dim), or (B, 1, dim) (the last token) if ``last_only``.

        ``x_last`` (B, 1, dim), optional, must equal ``x[:, -1:]``: passing it (computed
        separately by the caller) spares the backward pass the zero-filled gradient of a slice.
        """
        b, n, d = x.shape
        h, dh = self.heads, d // self.heads
        y = self.norm1(x)
        if self.last_only:
            if x_last is None:
                x_last = x[:, -1:]
            w_q, w_kv = self.qkv.weight.split([d, 2 * d], 0)
            b_q, b_kv = self.qkv.bias.split([d, 2 * d], 0)
            q = F.linear(self.norm1(x_last), w_q, b_q)
            k, v = F.linear(y, w_kv, b_kv).split(d, -1)
            x = x_last
            nq = 1
        else:
            q, k, v = self.qkv(y).split(d, -1)
            nq = n
        # split + view + transpose are views (their backward is one cat, not zero-fill + copy)
        q = q.view(b, nq, h, dh).transpose(1, 2)
        k = k.view(b, n, h, dh).transpose(1, 2)
        v = v.view(b, n, h, dh).transpose(1, 2)
        a = F.scaled_dot_product_attention(q, k, v)  # (B, h, nq, dh)
        x = x + self.proj(a.transpose(1, 2).reshape(b, nq, d))
        return x + self.ffn(self.norm2(x))


class CrossAttention(nn.Module):
    """One query vector attends over a token set: ``LN(q' + MHA(q', kv))`` with
    ``q' = W q``, then a feed-forward residual."""

    def __init__(self, q_dim: int, dim: int, heads: int, ffn_mult: int) -> None:
        super().__init__()
        self.dim, self.heads = dim, heads
        self.q_in = nn.Linear(q_dim, dim)
        self.norm_kv = nn.LayerNorm(dim)
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.ffn = nn.Sequential(
            nn.Linear(dim, ffn_mult * dim), nn.GELU(), nn.Linear(ffn_mult * dim, dim)
        )

    def forward(self, query: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        """query: (B, q_dim); tokens: (B, L, dim) -> (B, dim)."""
        b, n, d = tokens.shape
        h, dh = self.heads, d // self.heads
        x = self.q_in(query)  # (B, d)
        q = self.q(x).view(b, 1, h, dh).transpose(1, 2)
        k, v = self.kv(self.norm_kv(tokens)).split(d, -1)
        k = k.view(b, n, h, dh).transpose(1, 2)
        v = v.view(b, n, h, dh).transpose(1, 2)
        a = F.scaled_dot_product_attention(q, k, v)  # (B, h, 1, dh)
        x = x + self.proj(a.reshape(b, d))
        return x + self.ffn(self.norm2(x))


class GroupedLinear(nn.Module):
    """``G`` independent linear layers applied at once: (G, N, in) -> (G, N, out) by one bmm."""

    def __init__(self, groups: int, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(groups, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(groups, 1, out_dim))
        bound = 1.0 / math.sqrt(in_dim)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (G, N, in) -> (G, N, out)."""
        return torch.baddbmm(self.bias, x, self.weight)


class GroupedMLP(nn.Module):
    """``G`` independent Linear-ELU MLPs on (G, N, in) -> (G, N, out)."""

    def __init__(
        self, groups: int, in_dim: int, hidden: tuple[int, ...], out_dim: int, out_act: bool
    ) -> None:
        super().__init__()
        dims = (in_dim, *hidden, out_dim)
        self.layers = nn.ModuleList(
            GroupedLinear(groups, a, b) for a, b in zip(dims[:-1], dims[1:])
        )
        self.out_act = out_act

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1 or self.out_act:
                x = F.elu(x)
        return x
