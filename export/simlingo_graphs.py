"""The MLP head's exported graphs as torch functions, one to one with linkvla.core.contract.mlp_graph_table.

Notation as export/simlingo.py: T new tokens, P cached, A width, M image tokens, K target points, Q queries.

language serves SimLingo's prompt (T tokens, image rows and target points spliced in) and each greedy
answer step (T = 1, no image rows, no target points): one session, one copy of the decoder weights. driving
is the fixed-shape block that appends the Q queries after the cached prompt and answer.
"""

from __future__ import annotations

import torch
from torch import nn

from .graphs import VisionGraph  # LinkVLA's: it reads only model.vision, the same ImageEmbedder
from .qwen2_decoder import causal_mask
from .simlingo import SimLingo


def _cache(model: SimLingo, flat: tuple[torch.Tensor, ...]):
    layers = model.cfg.language.layers
    assert len(flat) == 2 * layers, f"expected {2 * layers} cache tensors, got {len(flat)}"
    return tuple((flat[2 * i], flat[2 * i + 1]) for i in range(layers))


class LanguageGraph(nn.Module):
    def __init__(self, model: SimLingo):
        super().__init__()
        self.model = model

    def forward(self, input_ids, image_embeds, image_positions, target_points, target_positions, position_ids, *past):
        m = self.model
        embeds = m.embed_prompt(input_ids, image_embeds, image_positions, target_points, target_positions)  # (1, T, A)
        t, p = input_ids.shape[1], past[0].shape[2]
        hidden, present = m.decoder(embeds, position_ids, causal_mask(t, p, embeds.device), _cache(m, past))
        last = m.head_text(hidden[:, -1:])[:, 0]  # (1, V)
        return (last, *(x for kv in present for x in kv))


class DrivingGraph(nn.Module):
    def __init__(self, model: SimLingo):
        super().__init__()
        self.model = model

    def forward(self, position_ids, *past):
        m = self.model
        q = m.driving.queries()  # (1, Q, A)
        hidden, _ = m.decoder(q, position_ids, causal_mask(q.shape[1], past[0].shape[2], q.device), _cache(m, past))
        return m.driving(hidden)  # (1, R, 2), (1, W, 2)


MLP_GRAPH_MODULES = {"vision": VisionGraph, "language": LanguageGraph, "driving": DrivingGraph}


def example_inputs(model: SimLingo, name: str, past_len: int = 4, seq: int = 8, image_tokens: int = 3):
    """Example arguments and torch.export dynamic-shape specs for one of the MLP head's graphs."""
    lc = model.cfg.language
    dims = {d: torch.export.Dim(d, min=lo, max=32768) for d, lo in
            (("seq", 2), ("past", 0), ("image_tokens", 0), ("targets", 0))}
    gen = torch.Generator().manual_seed(0)
    past = tuple(torch.randn(1, lc.kv_heads, past_len, lc.head_dim, generator=gen) for _ in range(2 * lc.layers))
    past_spec = tuple({2: dims["past"]} for _ in past)
    if name == "vision":
        side = model.cfg.vision.image_size
        return (torch.randn(2, 3, side, side, generator=gen),), ({0: torch.export.Dim("tiles", min=1, max=64)},)
    if name == "language":
        k = model.cfg.head.n_targets
        args = (torch.randint(0, lc.text_vocab, (1, seq), generator=gen), torch.randn(image_tokens, lc.hidden, generator=gen),
                torch.arange(1, 1 + image_tokens), torch.randn(k, 2, generator=gen),
                torch.arange(1 + image_tokens, 1 + image_tokens + k), torch.arange(past_len, past_len + seq)[None], *past)
        spec = ({1: dims["seq"]}, {0: dims["image_tokens"]}, {0: dims["image_tokens"]}, {0: dims["targets"]},
                {0: dims["targets"]}, {1: dims["seq"]}, past_spec)
        return args, spec
    if name == "driving":
        q = model.cfg.head.n_path + model.cfg.head.n_speed
        return (torch.arange(past_len, past_len + q)[None], *past), (None, past_spec)
    raise ValueError(f"unknown graph {name!r}")
