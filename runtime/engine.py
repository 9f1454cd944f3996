"""linkvla.runtime.Engine: camera frame + ego speed + navigation + instruction -> Plan, torch-free.

    engine = Engine.load("bundle", threads=2)
    plan = engine.plan(frame_bgr, speed=6.0, target=(30.0, -4.0), instruction="change to the left lane")
    plan.path        (20, 2) metres, ego frame (x forward, y right as in CARLA / SimLingo)
    plan.speed       (10, 2) metres: positions at 0.25 s .. 2.5 s
    engine.explain(frame_bgr, speed=6.0, target=(30.0, -4.0), path=p, speed_waypoints=s).text   # caption a trajectory
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from linkvla.core.contract import MLP
from linkvla.core.prompt import PromptError, SpecialIds, build_prompt
from linkvla.core.schedule import SIMLINGO_SCHEDULE, PlanSchedule, PlanTokens
from linkvla.core.simlingo_prompt import SimLingoTemplate, build_simlingo_prompt

from .bundle import Bundle
from .mlp_phases import MlpPhases
from .phases import DEFAULT_PREFILL_CHUNK, DEFAULT_SPIN, Phases, Timer
from .preprocess import ImageSpec, InputError, preprocess

PLANS = ("c2f", "ar")  # how an action-token bundle decodes
MLP_PLAN = "mlp"  # the one plan of an MLP-head bundle (SimLingo's); "c2f", every caller's default, means it too
DEFAULT_TARGET = (20.0, 0.0)  # metres: where to head when neither a target nor a command is given (linkvla-run)
# Plausibility of a plan (validity flag), relative to the schedule's spacing (1 m along the path, 0.25 s
# between speed waypoints): anything far off those is not a trajectory a controller should follow.
MAX_PATH_STEP = 3.0  # path spacings
MAX_FIRST_POINT = 3.0  # path spacings
MAX_SPEED_MPS = 40.0


@dataclass(frozen=True)
class Controls:
    """What a vehicle controller derives from a plan (SimLingo's agent; docs/runtime.md has the formulas)."""

    desired_speed: float  # m/s: |s_0 - s_2| / (2 speed intervals), SimLingo's |wp[0] - wp[2]| * 2
    brake: bool  # desired_speed < 0.4, or speed / desired_speed > 1.1
    lookahead_m: float  # clip(2 + 0.5 * speed, 2, 19)
    heading: float  # rad: atan2(y, x) of the path point at lookahead_m of arc length, positive to the right


def controls(path: np.ndarray, speed_wps: np.ndarray, speed: float, schedule: PlanSchedule = SIMLINGO_SCHEDULE) -> Controls:
    desired = float(np.linalg.norm(speed_wps[0] - speed_wps[2]) / (2 * schedule.speed_interval_s))
    brake = desired < 0.4 or (desired > 0 and speed / desired > 1.1)
    lookahead = float(np.clip(2.0 + 0.5 * speed, 2.0, 19.0))
    pts = np.vstack([np.zeros((1, 2)), path])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    aim = np.array([np.interp(lookahead, arc, pts[:, 0]), np.interp(lookahead, arc, pts[:, 1])])
    return Controls(desired_speed=desired, brake=bool(brake), lookahead_m=lookahead, heading=float(math.atan2(aim[1], aim[0])))


def plausibility(path: np.ndarray, speed_wps: np.ndarray, schedule: PlanSchedule = SIMLINGO_SCHEDULE) -> str | None:
    """None when the plan looks like a trajectory, else the reason it does not."""
    spacing, dt = schedule.path_spacing_m, schedule.speed_interval_s
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    if np.linalg.norm(path[0]) > MAX_FIRST_POINT * spacing:
        return f"path starts {np.linalg.norm(path[0]):.1f} m from the vehicle (expected about {spacing:g} m)"
    if steps.max() > MAX_PATH_STEP * spacing:
        i = int(steps.argmax())
        return f"path waypoints {i + 1} and {i + 2} are {steps[i]:.1f} m apart (expected about {spacing:g} m)"
    sp = np.vstack([np.zeros((1, 2)), speed_wps])
    jumps = np.linalg.norm(np.diff(sp, axis=0), axis=1)
    if jumps.max() > MAX_SPEED_MPS * dt:
        i = int(jumps.argmax())
        return f"speed waypoint {i + 1} moves {jumps[i]:.1f} m in {dt:g} s (over {MAX_SPEED_MPS:.0f} m/s)"
    return None


@dataclass(frozen=True)
class Plan:
    path: np.ndarray  # (n_path, 2) metres
    speed: np.ndarray  # (n_speed, 2) metres
    tokens: np.ndarray  # (n_path + n_speed,) codebook indices
    endpoints: np.ndarray  # (2,) codebook indices of the two goal predictions
    commentary: str | None
    commentary_tokens: np.ndarray  # (C,) vocabulary ids of the commentary, empty without cot
    timings_ms: dict[str, float]
    valid: bool
    reason: str
    controls: Controls
    plan: str = "c2f"
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {
            "plan": self.plan, "valid": self.valid, "reason": self.reason,
            "path": np.round(self.path, 3).tolist(), "speed_waypoints": np.round(self.speed, 3).tolist(),
            "tokens": self.tokens.tolist(), "commentary": self.commentary,
            "controls": {k: round(v, 4) if isinstance(v, float) else v for k, v in vars(self.controls).items()},
            "timings_ms": {k: round(v, 2) for k, v in self.timings_ms.items()}, **self.extra,
        }


@dataclass(frozen=True)
class Explanation:
    """A caption of a given trajectory (Engine.explain)."""

    text: str
    tokens: np.ndarray  # (C,) vocabulary ids
    timings_ms: dict[str, float]

    def to_dict(self) -> dict:
        return {"explanation": self.text, "timings_ms": {k: round(v, 2) for k, v in self.timings_ms.items()}}


def _points_array(target) -> np.ndarray:
    try:
        return np.asarray(target, float)
    except (TypeError, ValueError):
        raise PromptError(f"target must be (M, 2) points in metres, got {target!r}") from None


class Engine:
    def __init__(self, bundle: Bundle, threads: int = 2, vision_backend: str = "onnxruntime",
                 prefill_chunk: int | None = DEFAULT_PREFILL_CHUNK, spin: str = DEFAULT_SPIN):
        self.bundle, self.head = bundle, bundle.head
        self.tokenizer = bundle.tokenizer()
        self.special = SpecialIds.from_tokenizer(self.tokenizer)
        self.image_spec = ImageSpec.from_bundle(bundle.image)
        self.schedule = bundle.schedule
        if self.head == MLP:  # SimLingo: no action tokens, no codebook; its own prompt
            self.phases = MlpPhases(bundle, threads=threads, vision=vision_backend, spin=spin, prefill_chunk=prefill_chunk)
            self.layout = self.codebook = None
            self.template = SimLingoTemplate.from_dict(bundle.manifest["prompt"]["template"])
            self.max_answer = int(bundle.manifest["prompt"]["max_answer"])
            return
        self.phases = Phases(bundle, threads=threads, vision=vision_backend, prefill_chunk=prefill_chunk, spin=spin)
        self.layout, self.codebook, self.template = bundle.layout, bundle.codebook, bundle.template

    @classmethod
    def load(cls, bundle_dir: str | Path, threads: int = 2, verify: bool = True,
             vision_backend: str = "onnxruntime", prefill_chunk: int | None = DEFAULT_PREFILL_CHUNK,
             spin: str = DEFAULT_SPIN) -> "Engine":
        """Open a bundle (verifying version and file hashes) with onnxruntime's CPU provider; the vision graph
        on `vision_backend` ("onnxruntime", or "openvino" with the openvino extra); a prompt longer than
        `prefill_chunk` tokens prefilled in chunks (None: in one call); `spin`: how onnxruntime's thread pools
        wait for work (phases.SPIN)."""
        return cls(Bundle.open(bundle_dir, verify=verify), threads=threads, vision_backend=vision_backend,
                   prefill_chunk=prefill_chunk, spin=spin)

    @property
    def n_image_tokens(self) -> int:
        return self.image_spec.tiles * self.bundle.image["tokens_per_tile"]

    def plan(
        self,
        image: np.ndarray,
        *,
        speed: float,
        target: np.ndarray | tuple | None = None,
        command: str | None = None,
        instruction: str | None = None,
        plan: str = "c2f",
        cot: bool = False,
        max_commentary: int = 48,
        color: str = "bgr",
    ) -> Plan:
        """One frame -> one Plan. Raises InputError / PromptError on bad input, never a deep traceback."""
        if self.head == MLP:
            if plan not in ("c2f", MLP_PLAN):
                raise InputError(f"plan {plan!r} decodes action tokens; SimLingo's bundle plans with its MLP heads only")
            return self._plan_mlp(image, speed=speed, target=target, command=command, instruction=instruction, cot=cot,
                                  color=color)
        if plan not in PLANS:
            raise InputError(f"plan must be one of {PLANS}, got {plan!r}")
        timer = Timer()
        pixels, prompt = self._inputs(timer, image, color, speed=speed, target=target, command=command,
                                      instruction=instruction, goals=not cot)
        if cot:
            stop = (self.layout.path_goal, self.special.im_end, self.special.endoftext)
            tokens = self.phases.plan_cot(pixels, prompt.ids, prompt.image_positions, stop, max_commentary, plan, timer)
        elif plan == "c2f":
            tokens = self.phases.plan_c2f(pixels, prompt.ids, prompt.image_positions, timer)
        else:
            tokens = self.phases.plan_ar(pixels, prompt.ids, prompt.image_positions, timer)
        return self._finish(tokens, timer, speed, plan, cot)

    def _plan_mlp(self, image, *, speed, target, command, instruction, cot: bool, color: str) -> Plan:
        """SimLingo's plan: prompt, greedy answer (a commentary with cot), then the driving queries."""
        timer = Timer()
        with timer("preprocess"):
            pixels = self._pixels(image, color)
        with timer("prompt"):
            prompt = self._mlp_prompt(speed, target, command, instruction, cot)
        answer, path, speed_wps = self.phases.plan(pixels, prompt, self.special.im_end, self.max_answer, timer)
        with timer("decode_tokens"):
            path, speed_wps = path.astype(np.float64), speed_wps.astype(np.float64)
            why = plausibility(path, speed_wps, self.schedule)
            ctl = controls(path, speed_wps, speed, self.schedule)
        words = [t for t in answer if t != self.special.im_end]
        return Plan(path=path, speed=speed_wps, tokens=np.zeros(0, np.int64), endpoints=np.zeros(0, np.int64),
                    commentary=self.tokenizer.decode(words) if cot else None,
                    commentary_tokens=np.asarray(words if cot else [], np.int64), timings_ms=timer.with_total(),
                    valid=why is None, reason=why or "ok", controls=ctl, plan=MLP_PLAN,
                    extra={"backends": self.phases.backends, "answer": self.tokenizer.decode(words),
                           "answer_tokens": len(answer)})

    def _mlp_prompt(self, speed, target, command, instruction, cot: bool):
        if command is not None or instruction:
            raise PromptError("SimLingo's bundle plans from its two route targets: give target points, not a command "
                              "or an instruction (its checkpoint reads no instruction in this prompt)")
        if target is None:
            raise PromptError("SimLingo's bundle needs its two route targets: give --target \"X1,Y1;X2,Y2\" in metres")
        return build_simlingo_prompt(self.tokenizer, self.template, n_image_tokens=self.n_image_tokens, speed=speed,
                                     target=target, cot=cot)

    def check_inputs(self, *, speed: float, target: np.ndarray | tuple | None = None, command: str | None = None,
                     instruction: str | None = None) -> None:
        """Raise PromptError if plan() would refuse these inputs on every frame: the prompt they make does not
        build (speed out of range, not exactly one navigation input, a target off the action grid, text with
        the tokenizer's special tokens). The same code path as plan(), without an image; the zenoh service
        checks each input update with it before taking it (docs/bridge.md)."""
        if self.head == MLP:
            self._mlp_prompt(speed, target, command, instruction, cot=False)
            return
        build_prompt(self.tokenizer, self.layout, self.codebook, n_image_tokens=self.n_image_tokens, speed=speed,
                     target=None if target is None else _points_array(target), command=command,
                     instruction=instruction, template=self.template)

    def explain(
        self,
        image: np.ndarray,
        *,
        speed: float,
        path: np.ndarray,
        speed_waypoints: np.ndarray,
        target: np.ndarray | tuple | None = None,
        command: str | None = None,
        max_tokens: int = 32,
        color: str = "bgr",
    ) -> Explanation:
        """Action understanding (paper, section 3.2): caption a given trajectory, for example another planner's.

        path (n_path, 2) and speed_waypoints (n_speed, 2) in metres, ego frame, as Plan.path / Plan.speed.
        """
        if self.head == MLP:
            raise InputError("explain: SimLingo's MLP heads cannot read a trajectory back; captioning needs an "
                             "action-token (LinkVLA) bundle")
        path, speed_wps = (np.asarray(a, np.float64) for a in (path, speed_waypoints))
        n_path, n_speed = self.schedule.n_path, self.schedule.n_speed
        if path.shape != (n_path, 2) or speed_wps.shape != (n_speed, 2):
            raise InputError(f"explain: expected path ({n_path}, 2) and speed_waypoints ({n_speed}, 2) in metres, "
                             f"got {path.shape} and {speed_wps.shape}")
        timer = Timer()
        pixels, prompt = self._inputs(timer, image, color, speed=speed, target=target, command=command,
                                      trajectory=np.concatenate([path, speed_wps]))
        words = self.phases.describe(pixels, prompt.ids, prompt.image_positions,
                                     (self.special.im_end, self.special.endoftext), max_tokens, timer)
        return Explanation(text=self.tokenizer.decode(words), tokens=np.asarray(words, np.int64),
                           timings_ms=timer.with_total())

    def _inputs(self, timer: Timer, image: np.ndarray, color: str, *, speed: float, target, **prompt_kw):
        """The timed preprocess and prompt phases: frame -> (tiles, Prompt); prompt_kw go to build_prompt."""
        with timer("preprocess"):
            pixels = self._pixels(image, color)
        with timer("prompt"):
            prompt = build_prompt(self.tokenizer, self.layout, self.codebook, n_image_tokens=self.n_image_tokens,
                                  speed=speed, target=None if target is None else _points_array(target),
                                  template=self.template, **prompt_kw)
        return pixels, prompt

    def _pixels(self, image: np.ndarray, color: str) -> np.ndarray:
        pixels = preprocess(image, self.image_spec, color=color)
        if pixels.shape[0] != self.image_spec.tiles:
            raise InputError(f"this frame gives {pixels.shape[0]} tiles, the bundle was exported for "
                             f"{self.image_spec.tiles}; use a wider frame or re-export with --tiles {pixels.shape[0]}")
        return pixels

    def _finish(self, tokens: PlanTokens, timer: Timer, speed: float, plan: str, cot: bool) -> Plan:
        with timer("decode_tokens"):
            path, speed_wps = self.schedule.waypoints(self.codebook, tokens.tokens)
            why = plausibility(path, speed_wps, self.schedule)
            ctl = controls(path, speed_wps, speed, self.schedule)
        commentary = self.tokenizer.decode(tokens.commentary) if cot else None
        ms = timer.with_total()
        return Plan(path=path, speed=speed_wps, tokens=tokens.tokens, endpoints=tokens.endpoints, commentary=commentary,
                    commentary_tokens=np.asarray(tokens.commentary, np.int64),
                    timings_ms=ms, valid=why is None, reason=why or "ok", controls=ctl, plan=plan,
                    extra={"backends": self.phases.backends})
