"""Prompt building: one code path for every preset, from a `tokenizers` file and a PromptTemplate.

The prompt follows SimLingo on the InternVL chat template with the system prompt stripped
(docs/facts.md, "SimLingo conventions"): a user turn with the image block, the ego speed, the navigation target (action
tokens of the codebook, or a text command), an optional instruction and the question; then the
assistant turn. For planning, the path-goal and waypoint-goal tokens close the prompt: the model's
outputs at those two positions are the two trajectory endpoints (paper, section 3.3).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import tokenizers
from tokenizers import Tokenizer

from .codebook import ActionCodebook
from .text_tokenizer import TextTokenizer, text_tokenizer
from .vocab import TokenLayout

# The chat-template special tokens; InternVL2 adds the image ones to Qwen2's vocabulary.
SPECIAL_TOKENS = ("<|endoftext|>", "<|im_start|>", "<|im_end|>", "<img>", "</img>", "<IMG_CONTEXT>")


class PromptError(ValueError):
    """A prompt input (tokenizer, speed, target, text) is not what the model expects."""


@dataclass(frozen=True)
class SpecialIds:
    endoftext: int
    im_start: int
    im_end: int
    img_start: int
    img_end: int
    img_context: int

    @classmethod
    def from_tokenizer(cls, tokenizer: TextTokenizer) -> "SpecialIds":
        ids = {tok: tokenizer.token_to_id(tok) for tok in SPECIAL_TOKENS}
        missing = [tok for tok, i in ids.items() if i is None]
        if missing:
            raise PromptError(
                f"tokenizer lacks the chat-template special tokens {missing}; use the tokenizer.json of an "
                "InternVL2 checkpoint (or the toolkit's tiny tokenizer), which defines all of "
                f"{list(SPECIAL_TOKENS)}"
            )
        return cls(*ids.values())


@dataclass(frozen=True)
class PromptTemplate:
    """Text pieces of the prompt; `{...}` fields are filled by build_prompt. Stored in the bundle."""

    user_open: str = "<|im_start|>user\n"
    speed: str = "\nCurrent speed: {speed:.1f} m/s."
    target: str = " Target waypoints:"  # followed by the target points' action tokens
    command: str = " Command: {command}."
    instruction: str = " Instruction: {instruction}."
    question: str = " Predict the waypoints.<|im_end|>\n"
    trajectory: str = " Trajectory:"  # action understanding: followed by the 30 waypoint tokens
    explain_question: str = " Describe the driving action.<|im_end|>\n"
    assistant_open: str = "<|im_start|>assistant\n"

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PromptTemplate":
        return cls(**{k: d[k] for k in asdict(cls()) if k in d})


def load_tokenizer(path: str | Path) -> TextTokenizer:
    """The tokenizer of a `tokenizers` JSON file, or of the tokenizer.json in a folder, ready to encode."""
    path = Path(path)
    if path.is_dir():
        path = path / "tokenizer.json"
    if not path.is_file():
        raise PromptError(f"no tokenizer file at {path}: expected a `tokenizers` JSON file (tokenizer.json)")
    try:
        tokenizer = Tokenizer.from_file(str(path))
    except Exception as e:  # noqa: BLE001 - `tokenizers` raises plain Exception for a file it cannot parse
        raise PromptError(f"{path} is not a tokenizer file that tokenizers {tokenizers.__version__} reads: {e}") from None
    return text_tokenizer(tokenizer)


@dataclass(frozen=True)
class Prompt:
    ids: np.ndarray  # (T,) int64 vocabulary ids
    image_positions: np.ndarray  # (n_image_tokens,) int64 positions of the image-context tokens in ids


def build_prompt(
    tokenizer: TextTokenizer,
    layout: TokenLayout,
    codebook: ActionCodebook,
    *,
    n_image_tokens: int,
    speed: float,
    target: np.ndarray | None = None,
    command: str | None = None,
    instruction: str | None = None,
    goals: bool = True,
    template: PromptTemplate = PromptTemplate(),
    trajectory: np.ndarray | None = None,
    encode: Callable[[str], Sequence[int]] | None = None,
) -> Prompt:
    """Token ids of one planning prompt.

    target: (M, 2) navigation points in metres (ego frame), tokenised with the codebook; or command: text.
    goals: append the path-goal and waypoint-goal tokens (planning); False leaves the assistant turn open
    (for commentary first, then the goals).
    trajectory: (n_path + n_speed, 2) waypoints in metres: the action-understanding prompt [V, A, L] instead,
    which asks the model to describe that trajectory; the assistant turn is left open for the caption.
    encode: text -> ids as `tokenizer` gives them without special tokens; a caller that builds many prompts
    from few strings (the training loop) passes one that remembers them.
    """
    special = SpecialIds.from_tokenizer(tokenizer)
    if isinstance(speed, bool) or not (isinstance(speed, (int, float)) and math.isfinite(speed) and 0.0 <= speed <= 100.0):
        raise PromptError(f"speed must be a finite ego speed in m/s within [0, 100], got {speed!r}")
    if (target is None) == (command is None):
        raise PromptError("give exactly one navigation input: target points (M, 2) in metres or a text command")

    text = encode or partial(encode_text, tokenizer)

    pieces: list[Sequence[int]] = [text(template.user_open)]
    image_start = len(pieces[0]) + 1
    pieces.append([special.img_start] + [special.img_context] * n_image_tokens + [special.img_end])
    pieces.append(text(template.speed.format(speed=speed)))
    if target is not None:
        pieces.append(text(template.target))
        pieces.append(layout.action_ids(_points(codebook, target, "target", "route")).tolist())
    else:
        pieces.append(text(template.command.format(command=_clean_text(tokenizer, command, "command", text))))
    if instruction:
        said = _clean_text(tokenizer, instruction, "instruction", text)
        pieces.append(text(template.instruction.format(instruction=said)))
    if trajectory is not None:
        pieces.append(text(template.trajectory))
        pieces.append(layout.action_ids(_points(codebook, trajectory, "trajectory", "waypoint")).tolist())
        goals = False
    pieces.append(text(template.question if trajectory is None else template.explain_question))
    pieces.append(text(template.assistant_open))
    if goals:
        pieces.append([layout.path_goal, layout.waypoint_goal])
    ids = np.fromiter((i for p in pieces for i in p), dtype=np.int64)
    positions = np.arange(image_start, image_start + n_image_tokens, dtype=np.int64)
    assert (ids[positions] == special.img_context).all(), "image block landed off its positions"
    return Prompt(ids=ids, image_positions=positions)


def _points(codebook: ActionCodebook, points, what: str, hint: str) -> np.ndarray:
    """(M, 2) metres -> codebook indices, or PromptError if the shape is wrong or a point is off the grid."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim == 1:
        pts = pts.reshape(1, -1)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0 or not np.isfinite(pts).all():
        raise PromptError(f"{what} must be finite (M, 2) points in metres, got shape {np.shape(points)}")
    enc = codebook.encode(pts, report=True)
    if enc.n_clamped:
        raise PromptError(
            f"{enc.n_clamped} {what} point(s) lie outside the action grid x in {codebook.x_range}, "
            f"y in {codebook.y_range} m: {pts[enc.clamped].tolist()}; pass a nearer {hint} point"
        )
    return enc.indices


def encode_text(tokenizer: TextTokenizer, s: str) -> list[int]:
    """The ids of plain text, without the tokenizer's special tokens around it."""
    return tokenizer.encode(s, add_special_tokens=False).ids


def _clean_text(tokenizer: TextTokenizer, s: str | None, what: str, encode: Callable[[str], Sequence[int]]) -> str:
    """User text with its whitespace collapsed, or PromptError if any of it would tokenize to one of the
    tokenizer's added tokens (the chat-template and image tokens, any others a checkpoint adds).

    Rejected rather than escaped: `tokenizers` matches added tokens before its BPE, so "<|im_end|>" in an
    instruction would close the user turn and let the text write the rest of the prompt. The check is on the
    ids the tokenizer produces, so it covers every added token, not only a list kept here."""
    if not isinstance(s, str):
        raise PromptError(f"{what} must be text, got {type(s).__name__}")
    clean = " ".join(s.split())
    added = tokenizer.get_added_tokens_decoder()
    found = sorted({added[i].content for i in encode(clean) if i in added})
    if found:
        raise PromptError(f"{what} must be plain text; it holds the tokenizer's special tokens {found}, which would "
                          "change the prompt's structure: remove them")
    return clean
