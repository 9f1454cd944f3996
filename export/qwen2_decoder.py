"""The Qwen2 decoder of InternVL2-1B, written so that the KV cache is explicit input and output.

Notation
    B   batch            T   new tokens in this call       P   cached (past) tokens
    A   model width (896)            H   query heads (14)   Hkv  key/value heads (2)   hd  head dim (64)
    L   layers (24)                  F   MLP width (4864)

forward(embeds (B, T, A), positions (B, T), mask (B|1, 1, T, P+T) bool or None, past) -> (hidden (B, T, A), present)
with past / present a tuple of L (key, value) pairs, each (B, Hkv, P, hd) / (B, Hkv, P+T, hd). The caller
owns the cache, so each ONNX graph (prefill, refine, decode) is this one function with different shapes.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import LanguageConfig

KVCache = tuple[tuple[torch.Tensor, torch.Tensor], ...]


class RMSNorm(nn.Module):
    def __init__(self, dim: int, eps: float):
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x32 = x.float()
        x32 = x32 * torch.rsqrt(x32.pow(2).mean(-1, keepdim=True) + self.eps)
        return self.weight * x32.to(x.dtype)


def rotary(positions: torch.Tensor, head_dim: int, theta: float) -> tuple[torch.Tensor, torch.Tensor]:
    """positions (B, T) -> cos, sin (B, 1, T, hd), the rotate-half layout of Qwen2 / Llama."""
    inv_freq = 1.0 / theta ** (torch.arange(0, head_dim, 2, dtype=torch.float32, device=positions.device) / head_dim)
    freqs = positions.float()[..., None] * inv_freq  # (B, T, hd/2)
    emb = torch.cat([freqs, freqs], dim=-1)[:, None]  # (B, 1, T, hd)
    return emb.cos(), emb.sin()


def _rotate_half(x: torch.Tensor) -> torch.Tensor:
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat([-x2, x1], dim=-1)


def causal_mask(t: int, past: int, device: torch.device | None = None) -> torch.Tensor:
    """(1, 1, T, P+T) bool: new token i sees every cached token and new tokens 0..i."""
    i = torch.arange(t, device=device)[:, None]
    j = torch.arange(past + t, device=device)[None, :]
    return (j <= i + past)[None, None]


def block_mask(t: int, past: int, device: torch.device | None = None) -> torch.Tensor:
    """(1, 1, T, P+T) bool, all True: the C2F refinement block, whose T coarse tokens see each other and the prefix."""
    return torch.ones(1, 1, t, past + t, dtype=torch.bool, device=device)


class Attention(nn.Module):
    def __init__(self, cfg: LanguageConfig):
        super().__init__()
        self.cfg = cfg
        hd = cfg.head_dim
        self.wq = nn.Linear(cfg.hidden, cfg.heads * hd, bias=True)
        self.wk = nn.Linear(cfg.hidden, cfg.kv_heads * hd, bias=True)
        self.wv = nn.Linear(cfg.hidden, cfg.kv_heads * hd, bias=True)
        self.wo = nn.Linear(cfg.heads * hd, cfg.hidden, bias=False)
        self.fused = False  # LinkVLA.fuse_training_attention

    def forward(self, x, cos, sin, bias, past_k, past_v):
        b, t, _ = x.shape
        h, hkv, hd = self.cfg.heads, self.cfg.kv_heads, self.cfg.head_dim
        q = self.wq(x).reshape(b, t, h, hd).transpose(1, 2)  # (B, H, T, hd)
        k = self.wk(x).reshape(b, t, hkv, hd).transpose(1, 2)  # (B, Hkv, T, hd)
        v = self.wv(x).reshape(b, t, hkv, hd).transpose(1, 2)  # (B, Hkv, T, hd)
        q = q * cos + _rotate_half(q) * sin
        k = k * cos + _rotate_half(k) * sin
        k = torch.cat([past_k, k], dim=2)  # (B, Hkv, P+T, hd)
        v = torch.cat([past_v, v], dim=2)  # (B, Hkv, P+T, hd)
        # Training may run torch's fused kernel: the same function as the written-out form below (a test
        # checks), but for a row that sees nothing, padding that training never reads
        if self.fused and self.training:
            y = F.scaled_dot_product_attention(q, k, v, attn_mask=bias, enable_gqa=True)  # (B, H, T, hd)
            return self.wo(y.transpose(1, 2).reshape(b, t, h * hd)), k, v  # (B, T, H*hd) in
        g = h // hkv
        # Grouped-query attention without copying K/V per head: fold the g query heads of a group into rows.
        qg = q.reshape(b, hkv, g * t, hd)  # (B, Hkv, g*T, hd)
        att = (qg @ k.transpose(-2, -1)) * hd**-0.5  # (B, Hkv, g*T, P+T)
        att = att.reshape(b, hkv, g, t, -1)  # (B, Hkv, g, T, P+T)
        if bias is not None:  # None: every new token sees everything (refinement block, one-token decode)
            att = att + bias[:, :, None]  # (B|1, 1, 1, T, P+T): 0 where seen, the dtype's minimum where not
        att = att.softmax(dim=-1)
        y = att.reshape(b, hkv, g * t, -1) @ v  # (B, Hkv, g*T, hd)
        y = y.reshape(b, h, t, hd).transpose(1, 2).reshape(b, t, h * hd)  # (B, T, H*hd)
        return self.wo(y), k, v


class MLP(nn.Module):
    def __init__(self, cfg: LanguageConfig):
        super().__init__()
        self.gate = nn.Linear(cfg.hidden, cfg.intermediate, bias=False)
        self.up = nn.Linear(cfg.hidden, cfg.intermediate, bias=False)
        self.down = nn.Linear(cfg.intermediate, cfg.hidden, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.down(F.silu(self.gate(x)) * self.up(x))


class DecoderLayer(nn.Module):
    def __init__(self, cfg: LanguageConfig):
        super().__init__()
        self.attn_norm = RMSNorm(cfg.hidden, cfg.rms_eps)
        self.attn = Attention(cfg)
        self.mlp_norm = RMSNorm(cfg.hidden, cfg.rms_eps)
        self.mlp = MLP(cfg)

    def forward(self, x, cos, sin, bias, past_k, past_v):
        a, k, v = self.attn(self.attn_norm(x), cos, sin, bias, past_k, past_v)
        x = x + a
        return x + self.mlp(self.mlp_norm(x)), k, v


class Decoder(nn.Module):
    """Input embeddings in, final-norm hidden states and the present cache out. No embedding, no head:
    LinkVLA owns those, because the prompt splices image rows into the embeddings and planning reads
    only the action slice of the head."""

    def __init__(self, cfg: LanguageConfig):
        super().__init__()
        self.cfg = cfg
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(cfg.layers))
        self.norm = RMSNorm(cfg.hidden, cfg.rms_eps)

    def empty_cache(self, batch: int = 1, dtype: torch.dtype = torch.float32) -> KVCache:
        shape = (batch, self.cfg.kv_heads, 0, self.cfg.head_dim)
        return tuple((torch.zeros(shape, dtype=dtype), torch.zeros(shape, dtype=dtype)) for _ in self.layers)

    def forward(
        self, embeds: torch.Tensor, positions: torch.Tensor, mask: torch.Tensor | None, past: KVCache
    ) -> tuple[torch.Tensor, KVCache]:
        if len(past) != len(self.layers):
            raise ValueError(f"Decoder: past cache has {len(past)} layers, the model has {len(self.layers)}")
        cos, sin = rotary(positions, self.cfg.head_dim, self.cfg.rope_theta)
        # The mask as an additive bias, made once for all layers: a broadcast Add per layer is several times
        # cheaper in onnxruntime than a masked fill (Where), and gives the same softmax (the minimum plus a
        # score rounds to the minimum, whose exponential is 0).
        bias = None if mask is None else torch.zeros(mask.shape, dtype=embeds.dtype, device=embeds.device).masked_fill(
            ~mask, torch.finfo(embeds.dtype).min)  # (B|1, 1, T, P+T)
        x, present = embeds, []
        for layer, (pk, pv) in zip(self.layers, past, strict=False):
            x, k, v = layer(x, cos, sin, bias, pk, pv)
            present.append((k, v))
        return self.norm(x), tuple(present)
