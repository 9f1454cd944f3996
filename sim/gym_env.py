"""linkvla/Drive-v0: the closed-loop world as a Gymnasium environment, for driving your own policy in it.

    import gymnasium as gym
    env = gym.make("linkvla.sim.gym_env:linkvla/Drive-v0")   # gymnasium imports the module, which registers it
    obs, info = env.reset(seed=3)
    obs, reward, terminated, truncated, info = env.step(np.array([steer, throttle, brake]))

One step is one camera period (1 / camera_hz s, TICK_S ticks of vehicle and world with the action held).
    observation  image (H, W, 3) uint8 BGR front-camera frame (scaled by `scale`), speed (1,) m/s,
                 target (2, 2) the navigation targets in the ego frame, m
    action       (steer in [-1, 1], throttle in [0, 1], brake in [0, 1]), as the vehicle model takes them
    reward       the step's change of the running driving score (route completion so far x the penalties
                 so far): an episode's rewards sum to its driving score
    terminated   the route is finished; truncated: its time limit, or the car left the road by 10 m
    info         instruction (the text in force, or None), route_completion, driving_score, infractions,
                 events (this step's, as dicts)
The world is sample_world(seed); reset without a seed draws one from the environment's generator.
"""

from __future__ import annotations

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces
from linkvla.core.camera import SIMLINGO_CAMERA

from .drive import TICK_S, route_end, tick
from .render import draw
from .scoring import PENALTY, driving_score, infractions
from .vehicle import Vehicle
from .world import Pose, World, sample_world

ENV_ID = "linkvla/Drive-v0"


class DriveEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, camera_hz: float = 10.0, scale: float = 0.5, route_length: float = 250.0,
                 render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"DriveEnv: render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.ticks = max(1, int(round(1.0 / (camera_hz * TICK_S))))
        self.scale, self.route_length, self.render_mode = scale, route_length, render_mode
        h, w = int(SIMLINGO_CAMERA["height"] * scale), int(SIMLINGO_CAMERA["width"] * scale)
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "speed": spaces.Box(0.0, 100.0, (1,), np.float32),
            "target": spaces.Box(-1e3, 1e3, (2, 2), np.float32),
        })
        self.action_space = spaces.Box(np.array([-1.0, 0.0, 0.0], np.float32), np.array([1.0, 1.0, 1.0], np.float32))
        self.world: World | None = None

    def _pose(self) -> Pose:
        return Pose(self.veh.x, self.veh.y, self.veh.yaw)

    def _frame(self) -> np.ndarray:
        img = draw(self.world.view(self._pose(), self.s, self.frame_no))
        return cv2.resize(img, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_AREA) if self.scale != 1 else img

    def _obs(self) -> dict:
        inputs = self.world.inputs(self._pose(), self.s)
        return {"image": self._frame(), "speed": np.array([self.veh.v], np.float32),
                "target": np.clip(inputs["target"], -1e3, 1e3).astype(np.float32)}

    def _score(self) -> float:
        rc = min(100.0, 100.0 * max(self.s, 0.0) / self.world.route.length)
        return driving_score(rc, infractions(self.world, self.end), min(1.0, self.off_road / self.world.route.length))

    def _info(self, events: list) -> dict:
        return {"instruction": self.world.instruction(), "route_completion": min(100.0, 100.0 * self.s / self.world.route.length),
                "driving_score": self.score, "infractions": sum(e.kind in PENALTY for e in self.world.events),
                "events": [{"t": e.t, "kind": e.kind, **e.detail} for e in events]}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        world_seed = int(self.np_random.integers(0, 2**31 - 1)) if seed is None else int(seed)
        self.world = sample_world(world_seed, self.route_length)
        start = self.world.start_pose()
        self.veh = Vehicle(start.x, start.y, start.yaw, v=self.world.cruise)
        self.t, self.s, self.frame_no, self.off_road, self.end = 0.0, 0.0, 0, 0.0, ""
        self.score = 0.0
        return self._obs(), self._info([])

    def step(self, action):
        if self.world is None:
            raise RuntimeError("DriveEnv.step before reset: call reset(seed=...) first")
        steer, throttle, brake = (float(a) for a in np.clip(action, self.action_space.low, self.action_space.high))
        n = len(self.world.events)
        edges = self.world.route.edges()
        for _ in range(self.ticks):
            s0 = self.s
            self.t, self.s, d, _ = tick(self.world, self.veh, self.t, self.s, steer, throttle, brake)
            if not edges[0] <= d <= edges[-1]:
                self.off_road += abs(self.s - s0)
            self.end = route_end(self.world, self.t, self.s, d)
            if self.end:
                break
        self.frame_no += 1
        before, self.score = self.score, self._score()
        obs = self._obs()
        return (obs, self.score - before, self.end == "finished", self.end in ("timeout", "deviation"),
                self._info(self.world.events[n:]))

    def render(self):
        return None if self.world is None else self._frame()


# Gymnasium 1.x has no plugin entry points: importing this module (gym.make("linkvla.sim.gym_env:linkvla/Drive-v0")
# does) registers the environment in gymnasium's registry, as gymnasium's own environments do.
if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="linkvla.sim.gym_env:DriveEnv", max_episode_steps=2000)
