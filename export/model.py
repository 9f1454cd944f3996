"""LinkVLA: InternVL2 (vision encoder, projector, Qwen2 decoder) with the unified text + action vocabulary.

Notation
    B   batch        T   new tokens        P   cached tokens       A   model width
    V   unified vocabulary = K_text + K_action + 2 (TokenLayout)   K   action tokens (K_action)
    N   image tiles  S   image tokens per tile

The embedding has V rows in the order of linkvla.core.vocab.TokenLayout. The head is stored as two
matrices, head_text (K_text rows) and head_action (K + 2 rows: actions, then the two goal tokens), whose
concatenation is the unified head. The planner multiplies by head_action only, so a plan never touches the
151k text rows; and because it is a weight of its own, an ONNX graph stores it once instead of slicing
the full head on every call.
"""

from __future__ import annotations

import torch
from torch import nn

from .config import LinkVLAConfig
from .qwen2_decoder import Attention, Decoder, KVCache, block_mask, causal_mask
from .vision import ImageEmbedder, VisionAttention


class LinkVLA(nn.Module):
    def __init__(self, cfg: LinkVLAConfig):
        super().__init__()
        self.cfg = cfg
        self.layout = cfg.layout
        a = cfg.language.hidden
        self.vision = ImageEmbedder(cfg)
        self.embed = nn.Embedding(self.layout.vocab_size, a)
        self.decoder = Decoder(cfg.language)
        # untied, as InternVL2-1B's lm_head; together (K_text + K + 2, A) = (V, A)
        self.head_text = nn.Linear(a, self.layout.text_vocab, bias=False)
        self.head_action = nn.Linear(a, self.layout.vocab_size - self.layout.text_vocab, bias=False)

    @staticmethod
    def parameter_shapes(cfg: LinkVLAConfig) -> dict[str, tuple[int, ...]]:
        """Every parameter's shape, without allocating weights (built on the meta device)."""
        with torch.device("meta"):
            return {k: tuple(v.shape) for k, v in LinkVLA(cfg).state_dict().items()}

    def fuse_training_attention(self, on: bool = True) -> "LinkVLA":
        """In train() mode, run every attention layer through torch's fused kernel (F.scaled_dot_product_attention)
        instead of the written-out softmax(QK^T)V: the same function in fewer passes, not the same bits. eval()
        always runs the written-out form, which is what export traces."""
        for module in self.modules():
            if isinstance(module, (Attention, VisionAttention)):
                module.fused = on
        return self

    @property
    def codebook(self):
        return self.cfg.action.codebook()

    @property
    def schedule(self):
        return self.cfg.action.schedule()

    # ---- pieces the ONNX graphs are made of --------------------------------------------------------
    def embed_prompt(self, ids: torch.Tensor, image_embeds: torch.Tensor, image_positions: torch.Tensor) -> torch.Tensor:
        """ids (B, T), image_embeds (B*M, A), image_positions (M,) -> prompt embeddings (B, T, A).

        Rows at the image-context positions are replaced by the image embeddings, in order.
        """
        x = self.embed(ids)  # (B, T, A)
        b, m = ids.shape[0], image_positions.shape[0]
        if image_embeds.shape[0] != b * m:
            raise ValueError(f"embed_prompt: {image_embeds.shape[0]} image rows for {b} x {m} image positions")
        x = x.clone()
        x[:, image_positions] = image_embeds.reshape(b, m, -1).to(x.dtype)  # (B, M, A)
        return x

    def action_logits(self, hidden: torch.Tensor) -> torch.Tensor:
        """hidden (..., A) -> logits over the action tokens only (..., K)."""
        return self.head_action(hidden)[..., : self.layout.n_action]  # drop the two goal-token columns

    def text_logits(self, hidden: torch.Tensor) -> torch.Tensor:
        """hidden (..., A) -> logits over the whole unified vocabulary (..., V), for commentary."""
        return torch.cat([self.head_text(hidden), self.head_action(hidden)], dim=-1)

    def run(self, embeds: torch.Tensor, start: int, past: KVCache, block: bool = False) -> tuple[torch.Tensor, KVCache]:
        """Decoder over T new embeddings at positions start..start+T-1. block=True: the refinement block."""
        b, t, _ = embeds.shape
        positions = torch.arange(start, start + t, device=embeds.device).expand(b, t)  # (B, T)
        past_len = past[0][0].shape[2]
        mask = (block_mask if block else causal_mask)(t, past_len, embeds.device)
        return self.decoder(embeds, positions, mask, past)

    def forward(self, ids: torch.Tensor, pixels: torch.Tensor | None = None, image_positions: torch.Tensor | None = None) -> torch.Tensor:
        """Full causal pass for tests and training: ids (B, T) [+ tiles] -> unified logits (B, T, V)."""
        embeds = self.embed(ids) if pixels is None else self.embed_prompt(ids, self.vision(pixels), image_positions)
        hidden, _ = self.run(embeds, 0, self.decoder.empty_cache(ids.shape[0], embeds.dtype))
        return self.text_logits(hidden)


def init_weights(model: LinkVLA, seed: int = 0, std: float = 0.02) -> LinkVLA:
    """Deterministic random initialisation (the tiny default model, random real-size exports)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in sorted(model.named_parameters()):
            if name.endswith(("ls1", "ls2")):
                p.fill_(0.1)  # InternViT's layer-scale init
            elif "norm" in name and name.endswith("weight"):
                p.fill_(1.0)
            else:  # weights and biases alike: random biases keep parity tests from passing by accident
                p.normal_(0.0, std, generator=gen)
    return model
