"""The words of the synthetic world: instructions, commentary (chain of thought) and trajectory captions.

Instructions come from the Action Dreaming families (SimLingo; paper, appendix "Action Dreaming"), a few
paraphrases each. Commentary follows SimLingo's pattern: the route action, then the speed action and its
reason. A caption (the action-understanding target, [V, A, L]) is the canonical instruction of the
family the trajectory shows, so `family_of` can read a family back from any of these texts.
"""

from __future__ import annotations

import re

import numpy as np

from .scene import Scene

# family -> paraphrases; the first one is canonical (captions use it). {side}, {speed}, {object} are filled in.
FAMILIES: dict[str, tuple[str, ...]] = {
    "none": ("follow the road",),
    "faster": ("drive faster", "go faster", "speed up", "accelerate"),
    "slower": ("slow down", "drive slower", "reduce your speed"),
    "target_speed": ("drive at {speed} m/s", "change your speed to {speed} m/s", "keep a speed of {speed} m/s"),
    "lane_change": ("change to the {side} lane", "move one lane to the {side}", "switch to the {side} lane"),
    "stop": ("stop the car", "stop now", "come to a stop"),
    "objects": ("drive towards the {object}", "go to the {object}", "steer towards the {object}"),
}


def phrase(mode: str, variant: int = 0, *, side: str | None = None, target_speed: float | None = None,
           obj: tuple[str, str] | None = None) -> str:
    """Paraphrase `variant` (modulo their number; 0 is canonical) of a family, filled in: side "left" / "right",
    target_speed m/s, obj (colour, kind). The closed-loop world (sim/world.py) speaks through this too."""
    options = FAMILIES[mode]
    return options[variant % len(options)].format(side=side, speed=f"{target_speed:.0f}" if target_speed else "",
                                                  object=f"{obj[0]} {obj[1]}" if obj else "")


def _fill(template: str, scene: Scene) -> str:
    obj = scene.objects[scene.target_object] if scene.target_object is not None else None
    return template.format(side=scene.direction, speed=f"{scene.target_speed:.0f}" if scene.target_speed else "",
                           object=f"{obj.color} {obj.kind}" if obj else "")


def instruction(scene: Scene, rng: np.random.Generator | None = None) -> str | None:
    """The instruction text of a scene (a random paraphrase, or the canonical one without rng); None for none."""
    if scene.mode == "none":
        return None
    options = FAMILIES[scene.mode]
    return _fill(options[0] if rng is None else options[int(rng.integers(len(options)))], scene)


def _hazard(scene: Scene) -> str | None:
    """Why the expert brakes, if it does."""
    if scene.stop_line is not None:
        return "stop line"
    if scene.lead is not None and scene.expert.speed[-1, 0] < scene.speed * 2.5 - 0.5:
        return "car ahead"
    return None


def caption(scene: Scene) -> str:
    """The action-understanding target: what the scene's ground-truth trajectory does, in one sentence."""
    if scene.mode != "none":
        return _fill(FAMILIES[scene.mode][0], scene).capitalize() + "."
    hazard = _hazard(scene)
    if hazard == "stop line":
        return "Follow the road and stop at the stop line."
    if hazard == "car ahead":
        return "Follow the road and brake for the car ahead."
    return "Follow the road at a constant speed."


def commentary(scene: Scene) -> str:
    """SimLingo-style commentary: route action, speed action, reason."""
    mode = scene.mode
    if mode == "lane_change":
        return f"Change to the {scene.direction} lane because of the instruction. Keep the current speed."
    if mode == "objects":  # the side is seen, not said: saying it trains the picture's part of the plan
        side = "left" if scene.objects[scene.target_object].offset < 0 else "right"
        return f"Steer {side} towards the {_fill('{object}', scene)} because of the instruction. Keep the current speed."
    speed = {
        "faster": "Accelerate because of the instruction.",
        "slower": "Decelerate because of the instruction.",
        "stop": "Stop because of the instruction.",
        "target_speed": f"Drive at {scene.target_speed:.0f} m/s because of the instruction." if scene.target_speed else "",
    }.get(mode)
    if speed is None:
        hazard = _hazard(scene)
        speed = {"stop line": "Stop at the stop line.", "car ahead": "Decelerate because of the car ahead."}.get(
            hazard, "Keep the current speed since the road is clear.")
    return f"Follow the road. {speed}"


# Rules in order: the first that matches names the family.
_RULES: tuple[tuple[str, str], ...] = (
    ("objects", r"\btowards\b|\bgo to the\b"),
    ("lane_change", r"\blane to the (left|right)\b|\b(left|right) lane\b"),
    ("target_speed", r"\d+(\.\d+)? ?m/s"),
    ("none", r"\bfollow the road\b"),
    ("stop", r"\bstop\b"),
    ("faster", r"\bfaster\b|\bspeed up\b|\baccelerate\b"),
    ("slower", r"\bslow(er)?\b|\breduce\b|\bdecelerate\b"),
)


def family_of(text: str) -> str | None:
    """The instruction family a text names (an instruction, a caption), or None if it names none."""
    t = text.lower()
    for family, pattern in _RULES:
        if re.search(pattern, t):
            return family
    return None


def lane_side(text: str) -> str | None:
    m = re.search(r"\b(left|right)\b", text.lower())
    return m.group(1) if m else None


def corpus() -> list[str]:
    """Every phrase the world can say, for the tiny tokenizer's merges."""
    out = []
    for options in FAMILIES.values():
        for o in options:
            for side in ("left", "right"):
                for speed in range(2, 15):
                    for color in ("red", "blue", "yellow", "green"):
                        for kind in ("cone", "barrel", "box"):
                            phrase = o.format(side=side, speed=speed, object=f"{color} {kind}")
                            out += [phrase, phrase.capitalize() + "."]  # instruction and caption
    out += ["Follow the road and stop at the stop line.", "Follow the road and brake for the car ahead.",
            "Follow the road at a constant speed.", "Keep the current speed since the road is clear.",
            "Decelerate because of the car ahead.", "Stop at the stop line.", "because of the instruction.",
            "Accelerate", "Decelerate", "Stop", "Change to the left lane", "Change to the right lane",
            "Steer left towards the", "Steer right towards the"]
    return sorted(set(out))
