"""SimLingo's inference in torch, with a KV cache: the golden reference for its bundle's graphs and runtime.

    prompt   one causal pass over the prompt (image rows, target points spliced in)
    answer   greedy over the text head until <|im_end|> (kept in the sequence) or max_answer tokens
    driving  the Q queries after prompt and answer -> path (R, 2), speed waypoints (W, 2)

SimLingo (models/driving.py, models/language_model/llm.py) runs the same steps without a cache: every answer
token re-runs the whole sequence, and the queries go through one more full pass.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from linkvla.core.simlingo_prompt import SimLingoPrompt

from .simlingo import SimLingo

MAX_ANSWER = 100  # SimLingo's greedy_sample max_new_tokens (models/driving.py)


@dataclass(frozen=True)
class SimLingoPlan:
    answer: list[int]  # vocabulary ids, the stop token last if it was reached
    path: np.ndarray  # (R, 2) metres
    speed: np.ndarray  # (W, 2) metres
    last_logits: np.ndarray  # (V,) text logits at the prompt's last position
    image_embeds: np.ndarray  # (M, A) the vision graph's output for the frame


@torch.no_grad()
def simlingo_plan(model: SimLingo, pixels: torch.Tensor, prompt: SimLingoPrompt, stop_id: int,
                  max_answer: int = MAX_ANSWER) -> SimLingoPlan:
    image = model.vision(pixels)  # (M, A)
    embeds = model.embed_prompt(torch.from_numpy(prompt.ids)[None], image,
                                torch.from_numpy(prompt.image_positions), torch.from_numpy(prompt.target_points),
                                torch.from_numpy(prompt.target_positions))  # (1, T, A)
    hidden, cache = model.step(embeds, 0, model.decoder.empty_cache())
    last = logits = model.head_text(hidden[0, -1])  # (V,)
    pos, answer = embeds.shape[1], []
    while len(answer) < max_answer:
        token = int(logits.argmax())
        answer.append(token)
        hidden, cache = model.step(model.embed(torch.tensor([[token]])), pos, cache)
        pos += 1
        if token == stop_id:
            break
        logits = model.head_text(hidden[0, -1])
    hidden, _ = model.step(model.driving.queries(), pos, cache)
    path, speed = model.driving(hidden)
    return SimLingoPlan(answer=answer, path=path[0].numpy(), speed=speed[0].numpy(), last_logits=last.numpy(),
                        image_embeds=image.numpy())
