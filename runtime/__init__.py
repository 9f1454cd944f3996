"""linkvla.runtime: what runs on the vehicle. numpy, onnxruntime, OpenCV and tokenizers only; never torch.

The codebook, token layout and prompt live in linkvla.core (the runtime, export and training share them)
and are re-exported here, so `linkvla.runtime.ActionCodebook` and friends keep working.
"""

from linkvla.core.codebook import ActionCodebook, EncodeResult, coarse_trajectory
from linkvla.core.prompt import Prompt, PromptError, PromptTemplate, SpecialIds, build_prompt, load_tokenizer
from linkvla.core.vocab import TokenLayout

from .bundle import Bundle, BundleError
from .engine import Controls, Engine, Plan, controls
from .preprocess import InputError, preprocess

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
