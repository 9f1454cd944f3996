"""World views: the label is the expert's clean plan from the car's state, golden values by hand on a scripted
road; what the car executes is that plan with noise; the views are the same for the same seeds, and they show
what the loop shows and the scenes do not (drift off the centre, standing on a free road and driving off).
The label's speed is the scenes' careful driver's law: its golden values are that law's, derived by hand."""

import re

import numpy as np
import pytest
from linkvla.core.codebook import ActionCodebook
from linkvla.sim.controller import BRAKE_SPEED, Controller
from linkvla.sim.drive import observe
from linkvla.sim.language import family_of
from linkvla.sim.orders import Order
from linkvla.sim.scene import LANE_WIDTH
from linkvla.sim.seeds import WORLD_TRAIN_SEED
from linkvla.sim.vehicle import Vehicle
from linkvla.sim.world import Car, StopLine
from linkvla.sim.world_views import (
    DREAM_SHARE,
    DRIVE_OFF_MODES,
    DRIVE_OFF_TOP,
    NoisyExpert,
    dream_target_speed,
    world_training_views,
    world_views,
)


def fits(points: np.ndarray) -> bool:
    return not ActionCodebook().encode(points, report=True).n_clamped


def test_a_standing_car_on_a_free_road_is_labelled_with_the_drive_off_and_executes_it_with_noise(straight_world):
    world = straight_world(cruise=8.0)
    start = world.start_pose()
    cap = observe(world, Vehicle(start.x, start.y, start.yaw, v=0.0), 0.0, 0.0, 0.0, 0, sees=False)
    planner = NoisyExpert(np.random.default_rng(0), fits, p_view=1.0)
    planner.drift, planner.episode_end, planner.t = 0.3, 10.0, 0.0  # an offset held, inside a speed episode
    planner.scale = 0.5
    executed = planner(cap.obs)
    (view,) = planner.views
    # by hand: from standstill at the expert's 1.5 m/s^2 on a straight lane centre, d(t) = 0.75 t^2 ahead, and the
    # path 1 .. 20 m straight ahead
    t = 0.25 * np.arange(1, 11)
    np.testing.assert_allclose(view.truth.speed, np.stack([0.75 * t**2, np.zeros(10)], 1), atol=1e-9)
    np.testing.assert_allclose(view.truth.path, np.stack([np.arange(1.0, 21.0), np.zeros(20)], 1), atol=1e-9)
    assert Controller.target_speed(view.truth.speed) == pytest.approx(0.75)  # above the controller's brake line
    assert view.speed == 0.0 and view.offset == 0.0 and view.instruction is None and view.seed == world.seed
    np.testing.assert_allclose(view.targets, [[20.0, 0.0], [36.0, 0.0]], atol=1e-9)  # sim.world.TARGET_AHEAD
    # the drift decays towards 0 over the 0 s since the last call: unchanged; the car executes the plan moved and slowed
    np.testing.assert_allclose(executed.path, view.truth.path + [0.0, 0.3], atol=1e-9)
    np.testing.assert_allclose(executed.speed, 0.5 * view.truth.speed, atol=1e-12)


def _expert_at(world, speed: float, **kw):
    """(planner, observation): a NoisyExpert (`kw` its options) that kept the world's first frame, the car at its
    start pose at `speed`."""
    start = world.start_pose()
    cap = observe(world, Vehicle(start.x, start.y, start.yaw, v=speed), 0.0, 0.0, 0.0, 0, sees=False)
    planner = NoisyExpert(np.random.default_rng(0), fits, p_view=1.0, **kw)
    planner(cap.obs)
    return planner, cap.obs


def _label_at(world, speed: float) -> "np.ndarray":
    planner, obs = _expert_at(world, speed)
    (view,) = planner.views
    assert view.instruction == obs.instruction
    np.testing.assert_allclose(view.truth.speed[:, 1], 0.0, atol=1e-9)  # a straight lane centre
    return view.truth.speed[:, 0]


def test_the_label_stands_before_a_stop_line_by_the_scenes_law(straight_world):
    # the front (2.25 m ahead of the centre) 20 m from the line: by hand, sim.scene.expert_accel brakes to stand
    # 1.5 m before it, at 8^2 / (2 * 18.5) m/s^2
    world = straight_world(cruise=8.0, stops=[StopLine(s=22.25)])
    t = 0.25 * np.arange(1, 11)
    a = 64.0 / 37.0
    np.testing.assert_allclose(_label_at(world, 8.0), 8.0 * t - 0.5 * a * t**2, atol=1e-6)


@pytest.mark.parametrize("kappa", [0.025, -0.025])
def test_on_an_arc_the_label_stands_before_the_line_in_the_metres_its_lane_drives(arc_world, kappa):
    # lane 1 is a circle of radius R = 40 - sign(kappa) 3.5 m (the reference line's 40 m): a line at reference arc s
    # is s (1 - kappa 3.5) m ahead along it. Put the front 11.5 m from the line along the lane: by hand, the scenes'
    # law stands 1.5 m before it, 10 m out, at 8^2 / 20 m/s^2, from 2.5 s on; the waypoints on that circle
    lane = 1.0 - kappa * LANE_WIDTH
    world = arc_world(kappa, stops=[StopLine(s=(11.5 + 2.25) / lane)])
    start = world.start_pose()
    cap = observe(world, Vehicle(start.x, start.y, start.yaw, v=8.0), 0.0, 0.0, LANE_WIDTH, 0, sees=False)
    planner = NoisyExpert(np.random.default_rng(0), fits, p_view=1.0)
    planner(cap.obs)
    (view,) = planner.views
    t = 0.25 * np.arange(1, 11)
    radius = 1.0 / abs(kappa) - np.sign(kappa) * LANE_WIDTH
    a = 8.0 * t - 0.5 * 3.2 * t**2
    circle = np.stack([radius * np.sin(a / radius), np.sign(kappa) * radius * (1.0 - np.cos(a / radius))], axis=1)
    np.testing.assert_allclose(view.truth.speed, circle, atol=2e-3)


@pytest.mark.parametrize("car_speed", [0.0, 10.0])
def test_the_label_brakes_for_a_car_ahead_by_its_distance_not_its_speed(straight_world, car_speed):
    # the ego at 10 m/s on a 10 m/s road, a car's centre 20 m ahead in its lane, standing or at the ego's speed: by
    # hand, it is taken to drive at sqrt(2 * 3 * (20 - 4.5 - 4)) = sqrt(69) m/s, and the scenes' law brakes to that
    # over the gap 20 - (4 + sqrt(69)) at (69 - 100) / (2 * gap) m/s^2
    world = straight_world(cruise=10.0, cars=[Car(s=20.0, d=0.0, cruise=car_speed, color=(0, 0, 0), v=car_speed)])
    v_car = np.sqrt(69.0)
    a = (69.0 - 100.0) / (2.0 * (20.0 - 4.0 - v_car))
    t = 0.25 * np.arange(1, 11)
    th = (v_car - 10.0) / a
    want = np.where(t < th, 10.0 * t + 0.5 * a * t**2, 10.0 * th + 0.5 * a * th**2 + v_car * (t - th))
    np.testing.assert_allclose(_label_at(world, 10.0), want, atol=1e-6)


def test_the_label_slows_a_car_faster_than_the_road_to_its_speed(straight_world):
    # 10 m/s on an 8 m/s road, nothing in the way: down at 1.5 m/s^2 to 8, reached at 4/3 s, then held
    t = 0.25 * np.arange(1, 11)
    th = 4.0 / 3.0
    want = np.where(t < th, 10.0 * t - 0.75 * t**2, 10.0 * th - 0.75 * th**2 + 8.0 * (t - th))
    np.testing.assert_allclose(_label_at(straight_world(cruise=8.0), 10.0), want, atol=1e-6)


def test_under_a_stop_instruction_the_label_is_the_scenes_stop_dreamer(straight_world):
    # "stop" at 8 m/s: by hand, sim.scene.speed_law brakes at 8 / 1.5 m/s^2 and stands from 1.5 s: 6 m out
    world = straight_world(cruise=8.0, orders=[Order(s=0.0, mode="stop", variant=0)])
    start = world.start_pose()
    world.step(0.05, 0.05, start, 0.0, 0.0, 8.0)  # issues the order
    t = 0.25 * np.arange(1, 11)
    a = 8.0 / 1.5
    want = np.where(t < 1.5, 8.0 * t - 0.5 * a * t**2, 6.0)
    np.testing.assert_allclose(_label_at(world, 8.0), want, atol=1e-6)


def test_a_view_is_kept_only_where_its_label_fits_the_grid(straight_world):
    world = straight_world()
    start = world.start_pose()
    cap = observe(world, Vehicle(start.x, start.y, start.yaw, v=8.0), 0.0, 0.0, 0.0, 0, sees=False)
    planner = NoisyExpert(np.random.default_rng(0), lambda p: False, p_view=1.0)
    planner(cap.obs)
    assert planner.views == []


def test_the_same_seeds_give_the_same_views():
    a, b = world_views(40, WORLD_TRAIN_SEED, fits), world_views(40, WORLD_TRAIN_SEED, fits)
    assert len(a) == 40 and [(v.seed, v.t) for v in a] == [(v.seed, v.t) for v in b]
    for u, v in zip(a, b, strict=True):
        np.testing.assert_array_equal(u.truth.points(), v.truth.points())
    assert a[0].seed == WORLD_TRAIN_SEED and all(fits(v.truth.points()) for v in a)


def test_the_views_show_drift_and_a_standing_car_that_drives_off():
    views = world_views(400, WORLD_TRAIN_SEED, fits)
    offsets = np.abs([v.offset for v in views])
    assert (offsets > 0.5).mean() > 0.1  # the executed drift takes the car off its lane centre
    standing = [v for v in views if v.speed < 0.1]
    assert len(standing) > 20  # the standing episodes stop the car on a free road
    drives_off = [Controller.target_speed(v.truth.speed) > BRAKE_SPEED for v in standing]
    assert np.mean(drives_off) > 0.5  # and most labels there drive off: the expert stands only for a reason
    assert any(v.instruction is not None for v in views)


def test_world_views_refuses_a_negative_count():
    with pytest.raises(ValueError, match="n must be >= 0"):
        world_views(-1, WORLD_TRAIN_SEED, fits)
    assert world_training_views(0, fits) == []


def _dreams_at(world, speed: float, dream_seed: int) -> NoisyExpert:
    return _expert_at(world, speed, p_dream=1.0, dreams=np.random.default_rng(dream_seed))[0]


def test_on_a_clear_road_a_view_is_dreamt_again_slowing_by_the_scenes_laws(straight_world):
    # 8 m/s on an 8 m/s road: the view's own label holds 8 m/s (2 m a quarter second). Its twin, the same picture
    # told to slow, is driven by sim.scene.speed_law; by hand, speeds over successive 0.25 s step by a * 0.25 for a
    # constant a of -2 .. -1 m/s^2 (0.7 * 8 / 2.5 = 2.24 does not bind), and a named speed 2 .. 6 m/s is reached
    # within 1.5 s and held
    seen = {}
    for dream_seed in range(40):
        planner = _dreams_at(straight_world(cruise=8.0), 8.0, dream_seed)
        (view,), ((i, twin),) = planner.views, planner.twins
        assert i == 0 and view.instruction is None and twin.view == view.view and twin.speed == view.speed
        np.testing.assert_allclose(np.diff(view.truth.speed[:, 0], prepend=0.0), 2.0, atol=1e-6)
        family = family_of(twin.instruction)
        v = np.diff(twin.truth.speed[:, 0], prepend=0.0) / 0.25
        if family == "target_speed":
            target = float(re.search(r"(\d+) m/s", twin.instruction).group(1))
            assert 2.0 <= target <= 6.0
            np.testing.assert_allclose(v[6:], target, atol=1e-6)  # the intervals ending 1.75 .. 2.5 s
        else:
            assert family == "slower"
            accel = np.diff(v) / 0.25
            np.testing.assert_allclose(accel, accel[0], atol=1e-5)
            assert -2.0 <= accel[0] <= -1.0
        seen[family] = seen.get(family, 0) + 1
    assert set(seen) == {"target_speed", "slower"}


@pytest.mark.parametrize("road, dreamt", [
    ({"cars": [Car(s=20.0, d=0.0, cruise=0.0, color=(0, 0, 0), v=0.0)]}, False),  # a car the expert minds
    ({"cars": [Car(s=20.0, d=LANE_WIDTH, cruise=0.0, color=(0, 0, 0), v=0.0)]}, True),  # one in the next lane
    ({"stops": [StopLine(s=30.0)]}, False),  # a stop line within 40 m
    ({"stops": [StopLine(s=60.0)]}, True),  # and one beyond
])
def test_only_a_clear_road_is_dreamt_again(straight_world, road, dreamt):
    assert bool(_dreams_at(straight_world(**road), 8.0, 0).twins) == dreamt


def test_no_dream_below_the_speed_that_leaves_room_to_slow(straight_world):
    assert _dreams_at(straight_world(), 3.9, 0).twins == [] and _dreams_at(straight_world(), 4.0, 0).twins


def test_no_dream_while_an_order_is_in_force(straight_world):
    world = straight_world(orders=[Order(s=0.0, mode="lane_change", variant=0, direction="left")])
    world.step(0.05, 0.05, world.start_pose(), 0.0, 0.0, 8.0)  # issues the order
    assert world.active_order() is not None and _dreams_at(world, 8.0, 0).twins == []


@pytest.mark.parametrize("v0, allowed", [(8.0, range(2, 7)), (4.0, range(2, 3)), (14.0, range(2, 13))])
def test_a_dreamt_target_is_a_whole_speed_at_least_2_below(v0, allowed):
    rng = np.random.default_rng(0)
    assert {dream_target_speed(v0, rng) for _ in range(200)} == set(map(float, allowed))
    with pytest.raises(ValueError, match="2 m/s below 3.9"):
        dream_target_speed(3.9, rng)


def test_dreams_come_after_the_views_and_leave_them_as_they_were():
    # the first two routes have a car to mind or an order in force at every view; the third has clear views
    plain, dreamt = world_views(60, WORLD_TRAIN_SEED, fits), world_views(60, WORLD_TRAIN_SEED, fits, p_dream=1.0)
    assert len(dreamt) > len(plain) == 60
    for u, v in zip(plain, dreamt[:60], strict=True):
        assert (u.seed, u.t, u.instruction) == (v.seed, v.t, v.instruction)
        np.testing.assert_array_equal(u.truth.points(), v.truth.points())
    originals = {(v.seed, v.t): v for v in plain}
    for twin in dreamt[60:]:
        assert originals[(twin.seed, twin.t)].instruction is None
        assert family_of(twin.instruction) in DREAM_SHARE and fits(twin.truth.points())
    with pytest.raises(ValueError, match="p_dream and p_drive_off probabilities"):
        world_views(1, WORLD_TRAIN_SEED, fits, p_dream=1.5)
    with pytest.raises(ValueError, match="need their own generator"):
        NoisyExpert(np.random.default_rng(0), fits, p_dream=0.5)


def _drive_offs_at(world, speed: float, seed: int) -> NoisyExpert:
    return _expert_at(world, speed, p_drive_off=1.0, drive_offs=np.random.default_rng(seed))[0]


def _ordered(world, mode: str = "lane_change"):
    kw = {"direction": "left"} if mode == "lane_change" else {}
    world.orders.append(Order(s=0.0, mode=mode, variant=0, **kw))
    world.step(0.05, 0.05, world.start_pose(), 0.0, 0.0, 8.0)  # issues the order
    assert world.active_order() is not None
    return world


def test_under_a_lane_change_a_frame_is_also_seen_at_a_crawl_and_labelled_with_the_drive_off(straight_world):
    # 8 m/s on an 8 m/s road, told to change lanes: the view keeps 8 m/s. Its drive-off, the same picture at a crawl
    # v (half of them standing, else 0 .. 2 m/s), by hand speeds up at the expert's 1.5 m/s^2, d(t) = v t + 0.75 t^2
    # (v + 3.75 m/s at 2.5 s stays below the road's 8), along the same path
    speeds = []
    for seed in range(30):
        planner = _drive_offs_at(_ordered(straight_world(cruise=8.0)), 8.0, seed)
        (view,), ((i, crawl),) = planner.views, planner.twins
        assert i == 0 and crawl.instruction == view.instruction and family_of(crawl.instruction) == "lane_change"
        assert (crawl.seed, crawl.t, crawl.offset) == (view.seed, view.t, view.offset)
        np.testing.assert_array_equal(crawl.targets, view.targets)
        np.testing.assert_allclose(crawl.truth.path, view.truth.path, atol=1e-9)
        t = 0.25 * np.arange(1, 11)
        along = np.cumsum(np.linalg.norm(np.diff(crawl.truth.speed, axis=0, prepend=[[0.0, 0.0]]), axis=1))
        np.testing.assert_allclose(along, crawl.speed * t + 0.75 * t**2, atol=0.02)  # chords of a gently bending path
        speeds.append(crawl.speed)
    assert 0.0 in speeds and all(0.0 <= v <= DRIVE_OFF_TOP and round(v, 1) == v for v in speeds)
    assert 8 <= speeds.count(0.0) <= 22  # half of 30 standing


@pytest.mark.parametrize("line, drives_off", [(30.0, False), (60.0, True)])
def test_a_drive_off_stands_for_a_stop_line_the_expert_sees_and_drives_off_towards_one_beyond(straight_world, line,
                                                                                               drives_off):
    # within the expert's 40 m the scenes' law stands before the line (from a crawl it keeps at most the crawl); a
    # line 60 m out is beyond it, and the crawl speeds up as on a free road, 3.75 m/s in 2.5 s
    for seed in range(6):
        ((_, crawl),) = _drive_offs_at(_ordered(straight_world(stops=[StopLine(s=line)])), 8.0, seed).twins
        end = float(np.linalg.norm(crawl.truth.speed[-1] - crawl.truth.speed[-2])) / 0.25
        if drives_off:
            assert end == pytest.approx(crawl.speed + 3.75 - 0.1875, abs=0.02)  # the mean over the last 0.25 s
        else:
            assert end <= crawl.speed + 1e-6


@pytest.mark.parametrize("mode", ["stop", "slower", None])
def test_no_drive_off_without_an_order_that_leaves_the_speed_to_the_road(straight_world, mode):
    world = straight_world() if mode is None else _ordered(straight_world(), mode)
    assert mode not in DRIVE_OFF_MODES and _drive_offs_at(world, 8.0, 0).twins == []


def test_drive_offs_come_after_the_views_and_leave_them_and_the_dreams_as_they_were():
    dreamt = world_views(60, WORLD_TRAIN_SEED, fits, p_dream=1.0)
    both = world_views(60, WORLD_TRAIN_SEED, fits, p_dream=1.0, p_drive_off=0.2)
    key = lambda v: (v.seed, v.t, v.speed, v.instruction, v.truth.points().tobytes())  # noqa: E731
    assert [key(v) for v in both[:60]] == [key(v) for v in dreamt[:60]]
    assert set(map(key, dreamt[60:])) <= set(map(key, both[60:]))
    crawls = [v for v in both[60:] if key(v) not in set(map(key, dreamt[60:]))]
    assert crawls, "the first routes carry lane changes and objects orders"
    for v in crawls:
        assert family_of(v.instruction) in DRIVE_OFF_MODES and 0.0 <= v.speed <= DRIVE_OFF_TOP and fits(v.truth.points())
    with pytest.raises(ValueError, match=r"probabilities in \[0, 1\], got n=1, p_dream=0.0, p_drive_off=-0.1"):
        world_views(1, WORLD_TRAIN_SEED, fits, p_drive_off=-0.1)
    with pytest.raises(ValueError, match="need their own generator"):
        NoisyExpert(np.random.default_rng(0), fits, p_drive_off=0.5)
