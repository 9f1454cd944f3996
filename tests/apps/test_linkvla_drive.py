"""linkvla-drive end to end on the shipped default (one route), and its refusals."""

import json
from pathlib import Path

import numpy as np
import pytest
from linkvla.apps.drive import main, parse_latency
from linkvla.bench.closed_loop import Run, drive_routes, service_planner
from linkvla.core.can_layout import POINT_SCALE_M
from linkvla.runtime import Engine
from linkvla.runtime.bundle_cache import default_bundle
from linkvla.sim.drive import FALLBACK_BRAKE, drive
from linkvla.sim.latency import Fault, Latency
from linkvla.sim.planners import ModelPlanner
from linkvla.sim.seeds import ROUTE_SEED
from linkvla.sim.vehicle import BRAKE_DECEL

pytest.importorskip("zenoh")
from linkvla.bridge.vehicle_link import loopback  # noqa: E402


def test_two_jobs_write_the_report_one_process_would(tmp_path, capsys):
    out = tmp_path / "drive.json"
    assert main(["--routes", "2", "--jobs", "2", "--latency", "100", "--json", str(out), "--videos", "1",
                 "--video-dir", str(tmp_path / "v")]) == 0
    table = capsys.readouterr().out
    report = json.loads(out.read_text())
    assert set(report["summary"]) == set(report["routes"]) and len(report["summary"]) == 3
    assert "| expert |" in table and "| lane keeping |" in table
    model = next(k for k in report["summary"] if k not in ("expert", "lane keeping"))
    routes = report["routes"][model]
    seeds = [ROUTE_SEED, ROUTE_SEED + 1]
    assert [r["seed"] for r in routes] == seeds and all(r["latency_ms_p50"] == 100.0 and r["plans"] > 0 for r in routes)
    assert set(routes[0]["infractions"]) == {"collision_vehicle", "collision_static", "stop_run", "timeout"}
    assert report["settings"]["latency"] == "100 ms" and report["settings"]["jobs"] == 2 and report["cpu"]["model"]
    # one video, of the model's lower route; the other job's is deleted
    worst = min(routes, key=lambda r: (r["driving_score"], r["seed"]))["seed"]
    assert [p.name for p in (tmp_path / "v").iterdir()] == [f"route-{worst}.mp4"] == [Path(v).name for v in report["videos"]]
    # the second job drove the second route as this process does on its own (a fixed latency: deterministic)
    run = Run(bundle=report["settings"]["bundle"], plan="c2f", threads=1, vision_backend="onnxruntime",
              latency=Latency("fixed", ms=100), faults=(), camera_hz=10.0, shift=True, max_age=2.5, baselines=False,
              videos=0, video_dir=str(tmp_path), through_service=False, can_resolution=False)
    (alone,) = drive_routes(run, seeds[1:]).results[model]
    timings = ("seconds", "planner_ms_p50")
    assert {k: v for k, v in alone.to_dict().items() if k not in timings} == {
        k: v for k, v in routes[1].items() if k not in timings}


def test_a_profile_gives_its_measured_p50_and_p99(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('name = "x"\n[measured]\ntotal_p50_ms = 2300.0\ntotal_p99_ms = 2507.0\n')
    lat = parse_latency(str(p))
    assert (lat.kind, lat.p50_ms, lat.p99_ms) == ("profile", 2300.0, 2507.0)
    p.write_text('name = "x"\n[measured]\ntotal_p50_ms = 2300.0\ntotal_p99_ms = 2507.0\ncpu = "Xeon (amx_int8)"\n')
    assert parse_latency(str(p)).label() == "p (p50 2300, p99 2507 ms, measured on Xeon (amx_int8))"
    r = tmp_path / "r.json"
    r.write_text(json.dumps({"phases_ms": {"total": {"p50": 4.5, "p90": 5.0, "p99": 7.0}},
                             "cpu": {"model": "EPYC", "flags": ["avx2"]}}))
    assert parse_latency(str(r)).p99_ms == 7.0 and parse_latency(str(r)).cpu == "EPYC (avx2)"


@pytest.mark.parametrize("argv, says", [(["--latency", "soon"], "expected 'measured', milliseconds"),
                                        (["--latency", "-5"], "must be >= 0 ms"),
                                        (["--fault", "camera:1"], "expected KIND:START:SECONDS"),
                                        (["--fault", "rain:1:1"], "KIND is camera, stall or can"),
                                        (["--fault", "can:1:1"], "needs --through-service"),
                                        (["--through-service", "--can-resolution"], "rounded already"),
                                        (["--routes", "0"], "--routes >= 1"),
                                        (["--jobs", "3"], "give 1 to 2")])
def test_bad_flags_exit_2_and_say_what_was_expected(argv, says, capsys):
    assert main(argv) == 2
    assert says in capsys.readouterr().err


def test_a_profile_without_measured_numbers_is_refused(tmp_path, capsys):
    p = tmp_path / "p.toml"
    p.write_text('name = "x"\n')
    assert main(["--latency", str(p)]) == 2
    assert "needs a [measured] table" in capsys.readouterr().err


@pytest.fixture(scope="module")
def engine():
    return Engine.load(default_bundle())


def _through_service(engine, world, faults=()):
    with loopback(engine) as (link, service, bus):
        trace = drive(world, service_planner(engine, link, bus, "c2f", "service", faults), Latency("fixed", ms=100),
                      faults=faults)
        return trace, service.status(), link.counters


def test_a_route_through_the_service_and_can_drives_as_in_process_at_the_buss_resolution(engine, straight_world):
    """The only difference the wire makes is the DBC's 1 cm: rounded so in process, the loop drives the same."""
    trace, status, counters = _through_service(engine, straight_world(length=60.0))
    here = drive(straight_world(length=60.0), ModelPlanner(engine, resolution=POINT_SCALE_M), Latency("fixed", ms=100))
    assert trace.end == here.end == "finished" and trace.plans == here.plans == counters.plans == status["plans_out"]
    for name in ("x", "y", "yaw", "v", "fallback"):
        np.testing.assert_array_equal(trace.array(name), here.array(name), err_msg=name)
    assert status["can_send_errors"] == 0 and not counters.can_errors and counters.no_plan == 0


def test_can_send_errors_in_the_loop_bring_a_comfortable_stop_not_the_stale_plan(engine, straight_world):
    fault = Fault("can", 2.0, 1.0)
    trace, status, counters = _through_service(engine, straight_world(length=60.0), faults=(fault,))
    t, fallback, accel = trace.array("t"), trace.array("fallback").astype(bool), trace.array("accel")
    window = (t > fault.start + 0.15) & (t < fault.start + fault.seconds)  # the first lost plan applies 0.1 s in
    assert status["can_send_errors"] > 0 and counters.no_plan > 0
    assert fallback[window].all() and not fallback[t > fault.start + fault.seconds + 0.5].any()
    assert accel[window].min() >= -FALLBACK_BRAKE * BRAKE_DECEL - 0.01  # the fallback's 2.5 m/s^2, no harder
    assert trace.end == "finished"


def test_simlingos_bundle_is_refused_before_any_route_is_driven(simlingo, capsys):
    """Its prompt takes no instruction and the routes give them: refused at start, not a PromptError every frame."""
    assert main([str(simlingo.bundles["int8"]), "--routes", "1", "--no-baselines"]) == 2
    assert "SimLingo's MLP heads, whose prompt takes no instruction" in capsys.readouterr().err
