"""World views: frames of the closed-loop world's own routes, labelled with the privileged expert's plan, for training.

The scenes (sim/scene.py) are single frames on arcs of one curvature, the ego on its lane's centre at a speed it
keeps. The routes the model is judged on (sim/world.py) join straights and arcs by clothoids, carry traffic that
brakes, stop lines that clear, objects that come close, and instructions issued along the way; and the model,
driving its own plans, drifts off the centre and loses speed (docs/drive.md). So training also sees the world as
the loop shows it, the way the field gets its data: Bench2Drive's training set is driven in CARLA by a privileged
expert on routes apart from the evaluation's (docs/facts.md, "World views").

What the car executes is not what it is labelled with. As DART (Laskey et al., 2017) does, the expert drives the
route with noise in the plan it hands the controller, so that the car goes where an imperfect planner goes; each
kept frame is labelled with the clean plan the expert makes from that state, which is the way back:
    drift    the executed path is the clean one moved sideways by an Ornstein-Uhlenbeck offset (time constant
             DRIFT_TAU, sd DRIFT_SD, clipped to DRIFT_MAX): the car settles about 3 times that off the expert's
             path, up to about 1.5 m from its lane's centre (the recovery views' MAX_OFFSET)
    speed    episodes of SPEED_EPISODE s: the executed speed waypoints as they are, scaled by 0.2 .. 0.9 or by
             1.2 .. 1.5, or scaled to 0, so that the car slows, speeds or stands where the expert would drive
    label    the path ExpertPlanner joins from the frame's pose (its lane, the lane it changes to, the object
             it drives towards: sim/planners.py), driven at the scenes' own careful driver's speed law
             (sim.scene.expert_accel: brake for the nearest car it minds, taken at the speed its distance allows
             (follow_speed), and to stand before a stop line, both measured along the ego's lane, else speed up
             to the route's speed, or slow to it at FREE_ACCEL from above). One law for the
             scenes and the world's views, so that a stop line or a slower car asks the same of the plan in both
             (the expert's own law, a speed it may hold now, does not stop a 2.5 s plan before a line 20 m out);
             under a speed instruction (faster, slower, stop, a target speed, the "drive at" after a stop), the
             scenes' dreamer's law for it instead (sim.scene.speed_law), its draws from the planner's rng
A frame is kept with probability P_VIEW (one every 2 s or so at the loop's 10 Hz camera) when its label lies on
the action grid (`fits`). Views are drawn by sim.render.draw from their View, as the loop draws the camera.

Speed dreams (`p_dream`, 0 unless asked for): a kept frame on a clear road (no order in force, no car the expert
minds, no stop line within the expert's STOP_LINE_REACH_M) at DREAM_MIN_SPEED or more also gives, with that
probability, a twin: the same picture told to slow, or to slow to a named speed below its own, which the world
did not say (DREAM_SHARE), labelled with that family's speed law, as Action Dreaming redraws a scene's instruction
on the same frame (paper, appendix). Why: the world's own views are nine in ten without an instruction, labelled
"back up to the road's speed", and the world's target speeds are nearly all above the car's (most are the "drive
at" after a stop) and end as soon as the car is within 20 %, so the views show almost no plan slowing on words;
trained on them, the model drove on where told to slow (docs/notebook/2026-12-22-closed-loop-recipes.md, "Speed
dreams"). Why slowing alone: twins that also sped up taught the model to drive on towards the car ahead (there). The twins draw from their own generator,
so the views themselves are the same with them or without.

Drive-off views (`p_drive_off`, 0 unless asked for): any camera frame under an order that leaves the speed to the
road (DRIVE_OFF_MODES: change lanes, drive towards an object) is also kept, with that probability, seen at a crawl
(half of them standing, the rest 0 .. DRIVE_OFF_TOP m/s) and labelled by the same law from that speed, which drives
off (stop lines taken as far as the expert looks for them, STOP_LINE_REACH_M). Why: the scenes start at 1 m/s or
more and their lateral dreamers keep the speed they have, and the world's own views almost never stand under such
an order (none of 600 under an objects order were below 1 m/s), so a car brought to a stand by a fault with "go to
the green cone" in force was told to keep 0 m/s and stood for good (docs/notebook/2026-12-22-closed-loop-recipes.md,
"Drive-off views", which also shows what too many of them cost). The top reaches past the scenes' 1 m/s, where
keeping the speed would leave the car crawling. Their own generator too, so the views and the speed dreams are the
same with them or without.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from .drive import drive
from .language import FAMILIES, phrase
from .latency import Latency
from .planners import BRAKE, STOP_LINE_REACH_M, ExpertPlanner, Observation, Waypoints, lane_waypoints
from .render import View
from .scene import FREE_ACCEL, SPEED_LAW_MODES, STAND_OFF, Trajectory, distance, expert_accel, speed_law, target_speeds
from .seeds import RECOVERY_TRAIN_SEED, WORLD_TRAIN_SEED
from .world import EGO_LENGTH, sample_world

DRIFT_TAU, DRIFT_SD, DRIFT_MAX = 3.0, 0.2, 0.5  # s, m, m: the executed path's sideways offset
SPEED_EPISODE = (2.0, 5.0)  # s an episode of the executed speed lasts
# shares of episodes driven as planned, slowed (scale 0.2 .. 0.9), sped (1.2 .. 1.5), standing (scale 0)
SPEED_KINDS = (0.4, 0.3, 0.15, 0.15)
P_VIEW = 0.05  # share of the camera's frames kept: about one every 2 s, so that a route gives a few dozen
DREAM_SHARE = {"target_speed": 0.5, "slower": 0.5}  # the speed dreams' families (module docstring)
DREAM_MIN_SPEED = 4.0  # m/s: room to name a speed 2 m/s below, the lowest the scenes name being 2 (sim.scene)
DREAM_STREAM = 1  # the twins' generator: the world's seed and this
DRIVE_OFF_MODES = ("lane_change", "objects")  # orders that say nothing of the speed (sim.scene.dream)
DRIVE_OFF_TOP = 2.0  # m/s: the fastest crawl a drive-off view is seen at (module docstring)
DRIVE_OFF_STREAM = 2  # the drive-off views' generator: the world's seed and this


def follow_speed(distance: float) -> float:
    """m/s the label treats a car ahead as driving at: the speed from which the ego, braking at the expert's BRAKE
    (sim/planners.py), stands the scenes' STAND_OFF behind it were it standing, from the centres' distance (m) along the lane.

    Why not the car's own speed: one frame does not show it. Labelled with it, a car 12 m ahead meant "keep the
    speed" while following and "brake" when it braked, the same picture, and the model learnt to drive on
    (docs/figures/lead_braking.py measures how often it brakes in such frames). By the distance alone the label is
    what the frame shows, and a car followed at that speed is followed at the distance it allows (12.7 m at 5 m/s)."""
    return math.sqrt(2.0 * BRAKE * max(0.0, distance - EGO_LENGTH - STAND_OFF))


@dataclass(frozen=True)
class WorldView:
    """One kept frame: what the model gets (the picture's View, speed, targets, instruction) and its label."""

    seed: int  # the world's seed (sim.world.sample_world)
    t: float  # simulated time of the frame, s
    view: View
    speed: float  # m/s, rounded to 0.1 as the prompt writes it
    targets: np.ndarray  # (2, 2) navigation targets, ego frame
    instruction: str | None
    offset: float  # m from the centre of the lane the navigation follows (right positive)
    truth: Trajectory  # the expert's clean plan from this state, ego frame


def dream_target_speed(v0: float, rng: np.random.Generator) -> float:
    """A speed dream's target: one the scenes may name (sim.scene.target_speeds), below v0."""
    below = [x for x in target_speeds(v0) if x < v0]
    if not below:
        raise ValueError(f"dream_target_speed: no whole speed of 2 m/s or more lies 2 m/s below {v0} m/s "
                         f"(dreams need at least DREAM_MIN_SPEED = {DREAM_MIN_SPEED} m/s)")
    return float(below[int(rng.integers(len(below)))])


class NoisyExpert:
    """ExpertPlanner whose plan the car executes with noise (the module docstring); it keeps views as it goes."""

    name, sees = "noisy expert", False

    def __init__(self, rng: np.random.Generator, fits: Callable[[np.ndarray], bool], p_view: float = P_VIEW,
                 p_dream: float = 0.0, dreams: np.random.Generator | None = None,
                 p_drive_off: float = 0.0, drive_offs: np.random.Generator | None = None):
        if p_dream and dreams is None:
            raise ValueError("NoisyExpert: speed dreams (p_dream > 0) need their own generator, `dreams`")
        if p_drive_off and drive_offs is None:
            raise ValueError("NoisyExpert: drive-off views (p_drive_off > 0) need their own generator, `drive_offs`")
        self.expert, self.rng, self.fits, self.p_view = ExpertPlanner(), rng, fits, p_view
        self.p_dream, self.dreams = p_dream, dreams
        self.p_drive_off, self.drive_offs = p_drive_off, drive_offs
        self.drift, self.scale, self.episode_end, self.t = 0.0, 1.0, 0.0, 0.0
        self.views: list[WorldView] = []
        # (index of the view it follows, a speed dream or drive-off view): not counted as views
        self.twins: list[tuple[int, WorldView]] = []

    def _advance(self, t: float) -> None:
        dt, self.t = max(0.0, t - self.t), t
        decay = math.exp(-dt / DRIFT_TAU)
        noise = DRIFT_SD * math.sqrt(1.0 - decay * decay) * float(self.rng.standard_normal())
        self.drift = float(np.clip(self.drift * decay + noise, -DRIFT_MAX, DRIFT_MAX))
        if t >= self.episode_end:
            self.episode_end = t + float(self.rng.uniform(*SPEED_EPISODE))
            kind = int(self.rng.choice(len(SPEED_KINDS), p=SPEED_KINDS))
            self.scale = (1.0, float(self.rng.uniform(0.2, 0.9)), float(self.rng.uniform(1.2, 1.5)), 0.0)[kind]

    def _road(self, obs: Observation, d_target: float,
              reach: float = math.inf) -> tuple[tuple[float, float] | None, float | None]:
        """(lead, stop line) as the label's law takes them: the nearest car the expert minds, (distance, the speed
        its distance allows), and the distance to the nearest stop line not yet cleared (None where there is none).

        In the metres the plan drives (sim.route.Route.length_along); a scene's lead distance is where its car is
        drawn, and the world draws a car at its centre. Its speed is the one its distance allows (follow_speed),
        not its own, which one frame does not show. Stop lines beyond `reach` are left out."""
        w = obs.world
        cars = sorted(self.expert.ahead(obs, d_target), key=lambda c: c.s)
        lead = None
        if cars:
            dist = float(w.route.length_along(obs.s, cars[0].s, obs.d))
            lead = (dist, follow_speed(dist))
        lines = [float(w.route.length_along(obs.s, line.s, obs.d)) - EGO_LENGTH / 2
                 for line in w.stops if not line.cleared and line.s > obs.s]
        return lead, min((x for x in lines if x <= reach), default=None)

    def label(self, obs: Observation, d_target: float, blend: float, reach: float = math.inf) -> Trajectory:
        """The clean plan from this state: the expert's path, the scenes' careful driver's speed law (module
        docstring), in the ego frame; stop lines beyond `reach` left out (_road)."""
        v0 = round(obs.speed, 1)  # as the prompt states it, as a scene's v0
        order = obs.world.active_order()
        if order is not None and order.mode in SPEED_LAW_MODES:
            return self._along(obs, d_target, blend, speed_law(order.mode, v0, self.rng, order.target_speed))
        lead, line = self._road(obs, d_target, reach)
        accel, limit = expert_accel(v0, lead, line, free_speed=self.expert.cruise)
        if accel == 0.0 and limit is None and v0 > self.expert.cruise:  # nothing in the way, faster than the road
            accel, limit = -FREE_ACCEL, self.expert.cruise
        return self._along(obs, d_target, blend, (accel, limit))

    @staticmethod
    def _along(obs: Observation, d_target: float, blend: float, law: tuple[float, float | None]) -> Trajectory:
        """The expert's path with speed waypoints driven by `law` (acceleration, limit) from the prompt's speed."""
        wp = lane_waypoints(obs, d_target, blend, distance(round(obs.speed, 1), *law))
        return Trajectory(path=wp.path, speed=wp.speed)

    def _dreamable(self, obs: Observation, d_target: float) -> bool:
        """At DREAM_MIN_SPEED or more, no order in force, no car the expert minds, no stop line within STOP_LINE_REACH_M:
        nothing the picture shows or the words say asks for a speed, so a speed instruction is the one that decides."""
        if round(obs.speed, 1) < DREAM_MIN_SPEED or obs.world.active_order() is not None:
            return False
        lead, line = self._road(obs, d_target)
        return lead is None and (line is None or line > STOP_LINE_REACH_M)

    def _dream(self, obs: Observation, d_target: float, blend: float) -> tuple[str, Trajectory]:
        """A speed dream of this frame (module docstring): the instruction and its label."""
        rng = self.dreams
        modes = tuple(DREAM_SHARE)
        mode = modes[int(rng.choice(len(modes), p=list(DREAM_SHARE.values())))]
        v0 = round(obs.speed, 1)
        target = dream_target_speed(v0, rng) if mode == "target_speed" else None
        text = phrase(mode, int(rng.integers(len(FAMILIES[mode]))), target_speed=target)
        return text, self._along(obs, d_target, blend, speed_law(mode, v0, rng, target))

    def __call__(self, obs: Observation) -> Waypoints:
        aim = self.expert.aim(obs)
        clean = self.expert.plan(obs, *aim)
        self._advance(obs.t)
        w = obs.world
        if self.rng.random() < self.p_view:
            truth = self.label(obs, *aim)
            if self.fits(truth.points()):
                kept = self._seen(obs, truth, frame=len(self.views))
                self.views.append(kept)
                # no draw without dreams: the views of recipes without them stay as they were
                if self.p_dream and self._dreamable(obs, aim[0]) and self.dreams.random() < self.p_dream:
                    text, dreamt = self._dream(obs, *aim)
                    if self.fits(dreamt.points()):
                        self.twins.append((len(self.views) - 1, replace(kept, instruction=text, truth=dreamt)))
        order = w.active_order()
        # no draw without drive-offs: the views and dreams of recipes without them stay as they were
        if (self.p_drive_off and order is not None and order.mode in DRIVE_OFF_MODES
                and self.drive_offs.random() < self.p_drive_off):
            self._drive_off(obs, aim)
        return Waypoints(path=clean.path + np.array([0.0, self.drift]), speed=clean.speed * self.scale)

    def _drive_off(self, obs: Observation, aim: tuple[float, float]) -> None:
        """Keep this frame at a crawl, labelled from it (module docstring, "Drive-off views")."""
        rng = self.drive_offs
        crawl = replace(obs, speed=0.0 if rng.random() < 0.5 else round(float(rng.uniform(0.0, DRIVE_OFF_TOP)), 1))
        # Stop lines as far as the expert looks for them: the scenes' law takes a line at any distance, and from a
        # crawl 89 m before one it keeps the crawl. A lateral order's label draws nothing from self.rng.
        truth = self.label(crawl, *aim, reach=STOP_LINE_REACH_M)
        if self.fits(truth.points()):
            self.twins.append((len(self.views) - 1, self._seen(crawl, truth, frame=len(self.views) + len(self.twins))))

    @staticmethod
    def _seen(obs: Observation, truth: Trajectory, frame: int) -> WorldView:
        """The kept frame of `obs` with its label; `frame` varies the sensor noise (sim.world.World.view)."""
        w = obs.world
        return WorldView(seed=w.seed, t=round(obs.t, 2), view=w.view(obs.pose, obs.s, frame), speed=round(obs.speed, 1),
                         targets=np.asarray(obs.target, float), instruction=obs.instruction,
                         offset=float(obs.d - w.route.lane_centre(w.lane)), truth=truth)


def world_views(n: int, first_seed: int, fits: Callable[[np.ndarray], bool], p_dream: float = 0.0,
                p_drive_off: float = 0.0) -> list[WorldView]:
    """n views from the routes of world seeds first_seed, first_seed + 1, ... driven in turn until n are kept,
    then the speed dreams and drive-off views made on the way to those n (module docstring; none at p_dream and
    p_drive_off 0); the same list for the same arguments, and the same n views whatever p_dream and p_drive_off."""
    if n < 0 or not 0.0 <= p_dream <= 1.0 or not 0.0 <= p_drive_off <= 1.0:
        raise ValueError(f"world_views: n must be >= 0 and p_dream and p_drive_off probabilities in [0, 1], got "
                         f"n={n}, p_dream={p_dream}, p_drive_off={p_drive_off}")
    views: list[WorldView] = []
    twins: list[WorldView] = []
    seed = first_seed
    while len(views) < n:
        planner = NoisyExpert(np.random.default_rng(seed), fits, p_dream=p_dream,
                              dreams=np.random.default_rng([seed, DREAM_STREAM]) if p_dream else None,
                              p_drive_off=p_drive_off,
                              drive_offs=np.random.default_rng([seed, DRIVE_OFF_STREAM]) if p_drive_off else None)
        drive(sample_world(seed), planner, Latency("fixed", 0.0))
        twins += [twin for i, twin in planner.twins if len(views) + i < n]
        views += planner.views
        seed += 1
    return views[:n] + twins


def world_training_views(n: int, fits: Callable[[np.ndarray], bool], p_dream: float = 0.0,
                         p_drive_off: float = 0.0) -> list[WorldView]:
    """n training views of the world's routes from world seed WORLD_TRAIN_SEED on, with their speed dreams and
    drive-off views (world_views). Here, not in sim/seeds.py: the runtime-only install imports seeds for the demo
    scenes, and the loop needs scipy."""
    views = world_views(n, WORLD_TRAIN_SEED, fits, p_dream, p_drive_off)
    if views and max(v.seed for v in views) >= RECOVERY_TRAIN_SEED:
        raise ValueError(f"world_training_views: {n} views take routes past seed {RECOVERY_TRAIN_SEED} (the recovery "
                         "scenes' block); ask for fewer")
    return views
