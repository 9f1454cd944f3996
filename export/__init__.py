"""linkvla.export: the PyTorch reference LinkVLA, checkpoint import and (later) ONNX export. Needs torch."""

from .config import ActionConfig, LanguageConfig, LinkVLAConfig, VisionConfig, preset
from .generate import PlanTokens, generate_ar, generate_c2f
from .model import LinkVLA, init_weights

__all__ = [
    "ActionConfig",
    "LanguageConfig",
    "LinkVLA",
    "LinkVLAConfig",
    "PlanTokens",
    "VisionConfig",
    "generate_ar",
    "generate_c2f",
    "init_weights",
    "preset",
]
