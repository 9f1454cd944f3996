"""linkvla.runtime: what runs on the vehicle. numpy, onnxruntime, OpenCV and tokenizers only; never torch."""

from .codebook import ActionCodebook, EncodeResult, coarse_trajectory
from .prompt import Prompt, PromptError, PromptTemplate, SpecialIds, build_prompt, load_tokenizer
from .vocab import TokenLayout

__all__ = [
    "ActionCodebook",
    "EncodeResult",
    "Prompt",
    "PromptError",
    "PromptTemplate",
    "SpecialIds",
    "TokenLayout",
    "build_prompt",
    "coarse_trajectory",
    "load_tokenizer",
]
