"""The two decoding plans in torch: the golden reference for the ONNX graphs and the runtime.

The planning prompt ends with the path-goal and waypoint-goal tokens (linkvla.core.prompt.build_prompt).
Their outputs are the endpoints of the path (20 points) and of the speed waypoints (10 points). Both plans
follow linkvla.core.schedule, which runtime/phases.py and train/sequences.py read too:

C2F (paper, section 3.3), three decoder passes' worth of work in two calls:
    prefill(prompt)                   -> endpoints p_20, s_10 at the two goal positions
    schedule.coarse                   -> coarse p_1..p_20, s_1..s_10, interpolated from the ego origin
    refine(30 coarse tokens | cache)  -> 30 refined tokens in one parallel pass (block mask)

AR baseline, endpoint first (the paper's reordering w_T, w_1, ..., w_{T-1}):
    prefill(prompt)                   -> p_20, s_10
    prefill([p_20, s_10] | cache)     -> p_1 (the chunk makes both endpoints explicit inputs)
    decode one token at a time        -> p_2..p_19, then s_1..s_9 (27 steps)
"""

from __future__ import annotations

import numpy as np
import torch
from linkvla.core.prompt import Prompt
from linkvla.core.schedule import AR_CHUNK, PlanTokens

from .model import LinkVLA
from .qwen2_decoder import KVCache


@torch.no_grad()
def prefill(model: LinkVLA, pixels: torch.Tensor, prompt: Prompt) -> tuple[torch.Tensor, KVCache]:
    """tiles (N, 3, h, w) + prompt -> hidden states (1, T, A) and the prompt's KV cache."""
    ids = torch.from_numpy(prompt.ids)[None]  # (1, T)
    if prompt.ids[-2:].tolist() != [model.layout.path_goal, model.layout.waypoint_goal]:
        raise ValueError("prefill: a planning prompt must end with the path-goal and waypoint-goal tokens")
    embeds = model.embed_prompt(ids, model.vision(pixels), torch.from_numpy(prompt.image_positions))
    return model.run(embeds, 0, model.decoder.empty_cache(1, embeds.dtype))


def _argmax(model: LinkVLA, hidden: torch.Tensor) -> np.ndarray:
    return model.action_logits(hidden).argmax(-1).numpy()


@torch.no_grad()
def generate_c2f(model: LinkVLA, pixels: torch.Tensor, prompt: Prompt) -> PlanTokens:
    sched, layout = model.schedule, model.layout
    hidden, cache = prefill(model, pixels, prompt)
    endpoints = _argmax(model, hidden[0, -2:])  # (2,)
    coarse = sched.coarse(model.codebook, endpoints)  # (n,)
    coarse_embeds = model.embed(torch.from_numpy(layout.action_ids(coarse))[None])  # (1, n, A)
    start = int(sched.block_positions(len(prompt.ids))[0])
    hidden, _ = model.run(coarse_embeds, start, cache, block=True)
    return PlanTokens(endpoints=endpoints, coarse=coarse, tokens=_argmax(model, hidden[0]))


@torch.no_grad()
def generate_ar(model: LinkVLA, pixels: torch.Tensor, prompt: Prompt) -> PlanTokens:
    sched, layout = model.schedule, model.layout
    hidden, cache = prefill(model, pixels, prompt)
    endpoints = _argmax(model, hidden[0, -2:])  # (2,)
    positions = sched.chain_positions(len(prompt.ids))
    chunk = model.embed(torch.from_numpy(layout.action_ids(endpoints))[None])  # (1, AR_CHUNK, A)
    hidden, cache = model.run(chunk, int(positions[0]), cache)
    generated = [int(_argmax(model, hidden[0, -1]))]
    for pos in positions[AR_CHUNK:]:
        step = model.embed(torch.tensor([[layout.action_ids(generated[-1])]]))  # (1, 1, A)
        hidden, cache = model.run(step, int(pos), cache)
        generated.append(int(_argmax(model, hidden[0, -1])))
    return PlanTokens(endpoints=endpoints, coarse=np.zeros(0, np.int64), tokens=sched.assemble(endpoints, generated))


@torch.no_grad()
def generate_commentary(model: LinkVLA, pixels: torch.Tensor, prompt: Prompt, stop_ids: tuple[int, ...],
                        max_tokens: int = 64, allow_goal: bool = True) -> list[int]:
    """Greedy commentary (chain of thought) after a prompt without goal tokens.

    Choices are the text tokens and the path-goal token: a model trained on [commentary, goals, actions]
    ends its commentary by predicting the path-goal token. Generation stops after a token in stop_ids
    (which should include path_goal and <|im_end|>) or after max_tokens; the stop token is returned last.
    The plan then continues as generate_c2f on prompt + commentary (without a final path_goal) + goals.
    allow_goal=False: text tokens only, for the caption of an action-understanding prompt (Engine.explain).
    """
    layout = model.layout
    allowed = torch.zeros(layout.vocab_size, dtype=torch.bool)
    allowed[: layout.text_vocab] = True
    allowed[layout.path_goal] = allow_goal
    ids = torch.from_numpy(prompt.ids)[None]
    embeds = model.embed_prompt(ids, model.vision(pixels), torch.from_numpy(prompt.image_positions))
    hidden, cache = model.run(embeds, 0, model.decoder.empty_cache(1, embeds.dtype))
    pos, out = len(prompt.ids), []
    while len(out) < max_tokens:
        logits = model.text_logits(hidden[0, -1]).masked_fill(~allowed, float("-inf"))
        out.append(int(logits.argmax()))
        if out[-1] in stop_ids:
            break
        hidden, cache = model.run(model.embed(torch.tensor([[out[-1]]])), pos, cache)
        pos += 1
    return out
