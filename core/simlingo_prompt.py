"""SimLingo's driving prompt, as its data pipeline and agent build it (docs/facts.md, "SimLingo's model").

    <|im_start|>user\\n<img><IMG_CONTEXT> x M</img>\\nCurrent speed: 5.2 m/s. Target waypoint:
    <TARGET_POINT><TARGET_POINT>. Predict the waypoints.<|im_end|><|im_start|>assistant\\n

InternVL's internlm2-chat template with its system prompt removed; its separator is <|im_end|> with no
newline. The question is "Predict the waypoints." (answer "Waypoints:") or, with chain of thought, "What
should the ego do next?" (answer: a commentary, then "Waypoints:"). The whole string is tokenized at once,
as SimLingo's datamodule does; the two <TARGET_POINT> tokens, which SimLingo adds to the tokenizer, mark the
rows its waypoint encoder fills with the two target points.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .prompt import Prompt, PromptError, SpecialIds
from .text_tokenizer import TextTokenizer

TARGET_TOKEN = "<TARGET_POINT>"
# What SimLingo's datamodule adds to InternVL2's tokenizer, in this order (dataloader/datamodule.py); the
# exporter adds the same, so the ids match SimLingo's.
SIMLINGO_ADDED = ("<WAYPOINTS>", "<WAYPOINTS_DIFF>", "<ORG_WAYPOINTS_DIFF>", "<ORG_WAYPOINTS>", "<WAYPOINT_LAST>",
                  "<ROUTE>", "<ROUTE_DIFF>", TARGET_TOKEN)


@dataclass(frozen=True)
class SimLingoTemplate:
    """Stored in the bundle. {speed} is SimLingo's round(speed, 1); {image} the image block."""

    user: str = "<|im_start|>user\n{image}\nCurrent speed: {speed} m/s. Target waypoint: <TARGET_POINT><TARGET_POINT>. "
    question: str = "Predict the waypoints."
    cot_question: str = "What should the ego do next?"
    close: str = "<|im_end|><|im_start|>assistant\n"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SimLingoTemplate":
        return cls(**{k: d[k] for k in asdict(cls()) if k in d})


@dataclass(frozen=True)
class SimLingoPrompt(Prompt):
    target_points: np.ndarray  # (K, 2) float32 metres, ego frame
    target_positions: np.ndarray  # (K,) int64 positions of the <TARGET_POINT> tokens in ids


def build_simlingo_prompt(tokenizer: TextTokenizer, template: SimLingoTemplate, *, n_image_tokens: int, speed: float,
                          target, cot: bool = False) -> SimLingoPrompt:
    """Token ids of SimLingo's prompt; target: its two route targets (2, 2) in metres, ego frame."""
    special = SpecialIds.from_tokenizer(tokenizer)
    target_id = tokenizer.token_to_id(TARGET_TOKEN)
    if target_id is None:
        raise PromptError(f"tokenizer lacks SimLingo's {TARGET_TOKEN} token; export the bundle from a SimLingo checkpoint")
    if isinstance(speed, bool) or not (isinstance(speed, (int, float)) and math.isfinite(speed) and 0.0 <= speed <= 100.0):
        raise PromptError(f"speed must be a finite ego speed in m/s within [0, 100], got {speed!r}")
    try:
        points = np.asarray(target, np.float32)
    except (TypeError, ValueError):
        raise PromptError(f"target must be SimLingo's two route targets, (2, 2) metres, got {target!r}") from None
    if points.shape != (2, 2) or not np.isfinite(points).all():
        raise PromptError(f"target must be SimLingo's two route targets as finite (2, 2) metres (the next target point "
                          f"and the one after), got shape {points.shape}; give --target \"X1,Y1;X2,Y2\"")
    image = "<img>" + "<IMG_CONTEXT>" * n_image_tokens + "</img>"
    text = template.user.format(image=image, speed=round(float(speed), 1))
    text += (template.cot_question if cot else template.question) + template.close
    ids = np.asarray(tokenizer.encode(text, add_special_tokens=False).ids, np.int64)
    image_positions = np.flatnonzero(ids == special.img_context).astype(np.int64)
    target_positions = np.flatnonzero(ids == target_id).astype(np.int64)
    if len(image_positions) != n_image_tokens or len(target_positions) != len(points):
        raise PromptError(f"the template gave {len(image_positions)} image and {len(target_positions)} target slots, "
                          f"expected {n_image_tokens} and {len(points)}; the bundle's template is not SimLingo's")
    return SimLingoPrompt(ids=ids, image_positions=image_positions, target_points=points,
                          target_positions=target_positions)
