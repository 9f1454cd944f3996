"""linkvla.runtime: what runs on the vehicle. numpy, onnxruntime, OpenCV and tokenizers only; never torch."""

from .bundle import Bundle, BundleError
from .codebook import ActionCodebook, EncodeResult, coarse_trajectory
from .engine import Controls, Engine, Plan, controls
from .preprocess import InputError, preprocess
from .prompt import Prompt, PromptError, PromptTemplate, SpecialIds, build_prompt, load_tokenizer
from .vocab import TokenLayout

__all__ = [
    "ActionCodebook",
    "Bundle",
    "BundleError",
    "Controls",
    "Engine",
    "InputError",
    "Plan",
    "controls",
    "preprocess",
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
