"""linkvla.sim: a small synthetic driving world for training and evaluating the tiny LinkVLA (numpy + OpenCV).

    scene.py     what a scene is, and its expert and dreamer ground truth from a kinematic model
    render.py    the front-camera picture of a scene, drawn with the runtime's camera model
    language.py  instructions (Action Dreaming families), commentary and trajectory captions
    metrics.py   the Action Dreaming success criteria, ADE and FDE
    evaluate.py  linkvla-eval: a held-out set through the onnxruntime runtime

Torch-free, so a bundle can be evaluated on the vehicle computer's own image.
"""

from .language import FAMILIES, caption, commentary, family_of
from .metrics import ade, fde, success
from .render import render
from .scene import MODES, Scene, Trajectory, sample_scene

__all__ = ["FAMILIES", "MODES", "Scene", "Trajectory", "ade", "caption", "commentary", "family_of", "fde",
           "render", "sample_scene", "success"]
