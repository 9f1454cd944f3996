"""linkvla.export: the PyTorch reference LinkVLA, checkpoint import, ONNX export and quantization. Needs torch."""

from .config import ActionConfig, LanguageConfig, LinkVLAConfig, VisionConfig, preset
from .generate import generate_ar, generate_c2f
from .model import LinkVLA, init_weights

__all__ = [
    "ActionConfig",
    "LanguageConfig",
    "LinkVLA",
    "LinkVLAConfig",
    "VisionConfig",
    "generate_ar",
    "generate_c2f",
    "init_weights",
    "preset",
]
