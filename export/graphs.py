"""The exported graphs as torch functions, one to one with the table in linkvla.core.contract.

Notation: T new tokens, P cached tokens, A model width, K action tokens, V unified vocabulary,
M image tokens, n = 30 action tokens (20 path + 10 speed), R / S rows asked for. Batch is 1.

decoder is the one the runtime runs: a chunk of T >= 1 tokens after P cached ones, causal or as a
block, with logits only at the rows asked for. It serves prefill (causal, action rows at the two goal
positions, text row at the last), the C2F refinement (block, action rows at all n) and one-token decode
steps, so one session holds one prepacked copy of the decoder weights. prefill, refine and decode are
the same function with those choices fixed in the graph (refine at a fixed n, for accelerators that need
static shapes); `linkvla-export --check` holds them and decoder to the same golden outputs.

Where the image splice happens: inside prefill. The graph takes token ids plus the image embeddings and
their positions, and scatters the image rows over the embedding lookup. The embedding table (V x A:
157k x 896 at real size) then lives only in the shared decoder weights, which prefill, refine and decode
need anyway; the runtime never holds a numpy copy of it, and the scatter costs one pass over M rows.

Every Linear here sees a 3-D input. The exporter then turns each into a MatMul on a transposed weight
that it folds into a constant once; a 2-D input would become a Gemm on the untransposed weight, and a
weight used both ways is stored in two layouts (twice in the bundle) or transposed on every call.
"""

from __future__ import annotations

import torch
from torch import nn

from .model import LinkVLA
from .qwen2_decoder import causal_mask


def _cache(model: LinkVLA, flat: tuple[torch.Tensor, ...]):
    layers = model.cfg.language.layers
    assert len(flat) == 2 * layers, f"expected {2 * layers} cache tensors (key, value per layer), got {len(flat)}"
    return tuple((flat[2 * i], flat[2 * i + 1]) for i in range(layers))


def _flat(present) -> tuple[torch.Tensor, ...]:
    return tuple(t for kv in present for t in kv)


class VisionGraph(nn.Module):
    def __init__(self, model: LinkVLA):
        super().__init__()
        self.model = model

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        return self.model.vision(pixel_values)  # (tiles, 3, S, S) -> (tiles * tokens_per_tile, A)


class PrefillGraph(nn.Module):
    """A causal chunk of T >= 2 tokens after P cached ones: the prompt (P = 0), or a chunk after commentary."""

    def __init__(self, model: LinkVLA):
        super().__init__()
        self.model = model

    def forward(self, input_ids, image_embeds, image_positions, position_ids, *past):
        m = self.model
        embeds = m.embed(input_ids)  # (1, T, A)
        embeds = embeds.index_copy(1, image_positions, image_embeds[None])  # (1, T, A), image rows spliced
        t, p = input_ids.shape[1], past[0].shape[2]
        hidden, present = m.decoder(embeds, position_ids, causal_mask(t, p, embeds.device), _cache(m, past))
        tail = hidden[:, -2:]  # (1, 2, A)
        goal_logits = m.action_logits(tail)  # (1, 2, K)
        last_logits = m.text_logits(tail[:, -1:])[:, 0]  # (1, V)
        return (goal_logits, last_logits, *_flat(present))


class RefineGraph(nn.Module):
    """The C2F refinement: n coarse tokens see each other and the whole prefix (no mask), one pass."""

    def __init__(self, model: LinkVLA):
        super().__init__()
        self.model = model

    def forward(self, coarse_tokens, position_ids, *past):
        m = self.model
        embeds = m.embed(coarse_tokens + m.layout.action_start)  # (1, n, A)
        hidden, _ = m.decoder(embeds, position_ids, None, _cache(m, past))
        action_logits = m.action_logits(hidden)  # (1, n, K)
        return action_logits.argmax(-1), action_logits


class DecodeGraph(nn.Module):
    """One token after P cached ones: commentary and the AR baseline."""

    def __init__(self, model: LinkVLA):
        super().__init__()
        self.model = model

    def forward(self, input_ids, position_ids, *past):
        m = self.model
        hidden, present = m.decoder(m.embed(input_ids), position_ids, None, _cache(m, past))
        return (m.text_logits(hidden)[:, 0], *_flat(present))  # (1, V)


class DecoderGraph(nn.Module):
    """T >= 1 new tokens after P cached ones -> action logits at action_rows, unified logits at text_rows."""

    def __init__(self, model: LinkVLA):
        super().__init__()
        self.model = model

    def forward(self, input_ids, image_embeds, image_positions, position_ids, block, action_rows, text_rows, *past):
        m = self.model
        embeds = m.embed(input_ids)  # (1, T, A)
        embeds = embeds.index_copy(1, image_positions, image_embeds[None])  # (1, T, A), image rows spliced
        t, p = input_ids.shape[1], past[0].shape[2]
        mask = causal_mask(t, p, embeds.device) | (block > 0)  # (1, 1, T, P+T); block: every key, as refine sees them
        hidden, present = m.decoder(embeds, position_ids, mask, _cache(m, past))
        action_logits = m.action_logits(hidden.index_select(1, action_rows))  # (1, R, K)
        text_logits = m.text_logits(hidden.index_select(1, text_rows))  # (1, S, V)
        return (action_logits, text_logits, *_flat(present))


GRAPH_MODULES = {"vision": VisionGraph, "prefill": PrefillGraph, "refine": RefineGraph, "decode": DecodeGraph,
                 "decoder": DecoderGraph}
