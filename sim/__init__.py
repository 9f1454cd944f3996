"""linkvla.sim: a small synthetic driving world for training and evaluating the tiny LinkVLA (numpy + OpenCV).

    scene.py     what a scene is, and its expert and dreamer ground truth from a kinematic model
    render.py    the front-camera picture of a scene, drawn with the runtime's camera model
    language.py  instructions (Action Dreaming families), commentary and trajectory captions
    metrics.py   the Action Dreaming success criteria, ADE and FDE
    evaluate.py  instruction following and scene reaction on a held-out set, through any planning engine
    seeds.py     which seeds serve what: training, held-out scenes, golden cases, the closed-loop routes

The closed loop (docs/drive.md; scipy and tqdm from the drive extra):
    route.py, world.py, orders.py, events.py   the road, what is on it, its rules and instructions
    vehicle.py, controller.py                  SimLingo's bicycle model and controller
    planners.py, latency.py, drive.py          who plans, how long it takes, the loop in simulated time
    scoring.py, video.py                       Bench2Drive's scores; videos of routes
    gym_env.py                                 the linkvla/Drive-v0 Gymnasium environment

Torch-free, and free of the runtime too: a planner is handed an engine. linkvla-eval and linkvla-drive (apps/)
wire a bundle in, so a bundle can be evaluated on the vehicle computer's own image.
"""

from .language import FAMILIES, caption, commentary, family_of
from .metrics import ade, fde, success
from .render import render
from .scene import MODES, Scene, Trajectory, sample_scene

__all__ = ["FAMILIES", "MODES", "Scene", "Trajectory", "ade", "caption", "commentary", "family_of", "fde",
           "render", "sample_scene", "success"]
