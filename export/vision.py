"""InternViT vision encoder and the mlp1 projector of InternVL2 (docs/facts.md, "InternVL2-1B").

Notation
    N   tiles (images) in a batch
    P   patches per tile = G * G, G = image_size / patch_size (32 for 448 / 14)
    D   vision width (1024)        H  heads (16)       hd = D / H
    A   language width (896): the projector's output, one row per image token
    S   image tokens per tile = (G / 2)^2 after pixel shuffle (256)
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import LinkVLAConfig, VisionConfig


class VisionEmbeddings(nn.Module):
    def __init__(self, cfg: VisionConfig):
        super().__init__()
        self.cfg = cfg
        self.class_embedding = nn.Parameter(torch.zeros(1, 1, cfg.hidden))
        self.patch_embedding = nn.Conv2d(3, cfg.hidden, kernel_size=cfg.patch_size, stride=cfg.patch_size)
        self.position_embedding = nn.Parameter(torch.zeros(1, 1 + cfg.grid**2, cfg.hidden))

    def _patch_positions(self, gh: int, gw: int) -> torch.Tensor:
        pos = self.position_embedding[:, 1:]  # (1, G*G, D)
        if gh == gw == self.cfg.grid:
            return pos
        # Bicubic resampling of the learned grid for another tile size, as InternViT's _get_pos_embed.
        g, d = self.cfg.grid, self.cfg.hidden
        pos = pos.reshape(1, g, g, d).permute(0, 3, 1, 2)  # (1, D, G, G)
        pos = F.interpolate(pos, size=(gh, gw), mode="bicubic", align_corners=False)
        return pos.permute(0, 2, 3, 1).reshape(1, gh * gw, d)  # (1, gh*gw, D)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        x = self.patch_embedding(pixels)  # (N, D, gh, gw)
        n, d, gh, gw = x.shape
        x = x.flatten(2).transpose(1, 2)  # (N, P, D)
        cls = self.class_embedding.expand(n, 1, d)  # (N, 1, D)
        pos = torch.cat([self.position_embedding[:, :1], self._patch_positions(gh, gw)], dim=1)  # (1, 1+P, D)
        return torch.cat([cls, x], dim=1) + pos  # (N, 1+P, D)


class VisionAttention(nn.Module):
    def __init__(self, cfg: VisionConfig):
        super().__init__()
        self.heads = cfg.heads
        self.qkv = nn.Linear(cfg.hidden, 3 * cfg.hidden, bias=cfg.qkv_bias)
        self.proj = nn.Linear(cfg.hidden, cfg.hidden)
        self.fused = False  # LinkVLA.fuse_training_attention

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, t, d = x.shape
        hd = d // self.heads
        qkv = self.qkv(x).reshape(n, t, 3, self.heads, hd).permute(2, 0, 3, 1, 4)  # (3, N, H, 1+P, hd)
        q, k, v = qkv[0], qkv[1], qkv[2]
        if self.fused and self.training:  # torch's fused kernel, the same function as below (a test checks)
            y = F.scaled_dot_product_attention(q, k, v)  # (N, H, 1+P, hd)
        else:
            att = (q @ k.transpose(-2, -1)) * (1.0 / math.sqrt(hd))  # (N, H, 1+P, 1+P)
            y = att.softmax(dim=-1) @ v  # (N, H, 1+P, hd)
        return self.proj(y.transpose(1, 2).reshape(n, t, d))  # (N, 1+P, D)


class VisionMLP(nn.Module):
    def __init__(self, cfg: VisionConfig):
        super().__init__()
        self.fc1 = nn.Linear(cfg.hidden, cfg.mlp)
        self.fc2 = nn.Linear(cfg.mlp, cfg.hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x)))


class VisionBlock(nn.Module):
    """Pre-norm block; ls1 / ls2 are InternViT's per-channel layer scales on both residual branches."""

    def __init__(self, cfg: VisionConfig):
        super().__init__()
        self.norm1 = nn.LayerNorm(cfg.hidden, eps=cfg.norm_eps)
        self.attn = VisionAttention(cfg)
        self.ls1 = nn.Parameter(torch.ones(cfg.hidden))
        self.norm2 = nn.LayerNorm(cfg.hidden, eps=cfg.norm_eps)
        self.mlp = VisionMLP(cfg)
        self.ls2 = nn.Parameter(torch.ones(cfg.hidden))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x)) * self.ls1
        return x + self.mlp(self.norm2(x)) * self.ls2


class VisionEncoder(nn.Module):
    """Tiles (N, 3, h, w), ImageNet-normalised -> hidden states (N, 1+P, D) of the last layer."""

    def __init__(self, cfg: VisionConfig):
        super().__init__()
        self.embeddings = VisionEmbeddings(cfg)
        self.blocks = nn.ModuleList(VisionBlock(cfg) for _ in range(cfg.layers))

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        x = self.embeddings(pixels)
        for block in self.blocks:
            x = block(x)
        return x  # InternVL2 uses the last layer (select_layer = -1) with no post-norm


def pixel_shuffle(x: torch.Tensor) -> torch.Tensor:
    """(N, G, G, D) -> (N, G/2, G/2, 4D): InternVL's pixel shuffle at ratio 0.5 (ps_version v2)."""
    n, w, h, c = x.shape
    x = x.reshape(n, w, h // 2, c * 2)  # (N, G, G/2, 2D)
    x = x.permute(0, 2, 1, 3)  # (N, G/2, G, 2D)
    x = x.reshape(n, h // 2, w // 2, c * 4)  # (N, G/2, G/2, 4D)
    return x.permute(0, 2, 1, 3)  # (N, G/2, G/2, 4D), back to (w, h) order as v2 does


class Projector(nn.Module):
    """mlp1: LayerNorm(4D) -> Linear(4D, A) -> GELU -> Linear(A, A)."""

    def __init__(self, vision_hidden: int, language_hidden: int, eps: float = 1e-5):
        super().__init__()
        self.norm = nn.LayerNorm(4 * vision_hidden, eps=eps)  # InternVL builds it with PyTorch's default eps
        self.fc1 = nn.Linear(4 * vision_hidden, language_hidden)
        self.fc2 = nn.Linear(language_hidden, language_hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(self.norm(x))))


class ImageEmbedder(nn.Module):
    """Tiles (N, 3, h, w) -> image embeddings (N * S, A), the rows spliced into the prompt."""

    def __init__(self, cfg: LinkVLAConfig):
        super().__init__()
        self.encoder = VisionEncoder(cfg.vision)
        self.projector = Projector(cfg.vision.hidden, cfg.language.hidden)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        x = self.encoder(pixels)[:, 1:]  # (N, P, D): drop the class token
        n, p, d = x.shape
        g = math.isqrt(p)
        x = pixel_shuffle(x.reshape(n, g, g, d))  # (N, G/2, G/2, 4D)
        x = self.projector(x.reshape(n, -1, 4 * d))  # (N, S, A)
        return x.reshape(-1, x.shape[-1])  # (N*S, A)
