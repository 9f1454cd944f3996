"""ServiceConfig and `linkvla-run --zenoh`: the frame-mode flags become the service's initial state, or are refused."""

import argparse
from pathlib import Path

import pytest
from linkvla.apps.run import main as run_main
from linkvla.bridge import service as service_module
from linkvla.bridge.config import InitialState, ServiceConfig, add_service_args, service_config
from linkvla.bridge.link_options import CanOptions, ZenohOptions
from linkvla.core.can_layout import DEADLINE_MS
from linkvla.profiling.profile_spec import Profile, ProfileError
from linkvla.runtime.engine import DEFAULT_TARGET


def _parse(argv):
    p = argparse.ArgumentParser()
    add_service_args(p)
    return p.parse_args(argv)


def test_the_service_flags_give_a_typed_config():
    args = _parse(["--zenoh", "--vehicle-id", "v7", "--deadline-ms", "900", "--connect", "tcp/127.0.0.1:1",
                   "--connect", "tcp/127.0.0.1:2", "--no-multicast-scouting", "--can", "virtual:x", "--can-fd"])
    cfg = service_config(args, plan="ar", cot=True, initial=InitialState(speed=4.0))
    assert cfg == ServiceConfig(prefix="linkvla/v7", deadline_ms=900.0, plan="ar", cot=True, initial=InitialState(speed=4.0),
                                zenoh=ZenohOptions(connect=("tcp/127.0.0.1:1", "tcp/127.0.0.1:2"), multicast_scouting=False),
                                can=CanOptions(bus="virtual:x", fd=True))
    assert service_config(_parse(["--prefix", "fleet/a/"]), plan="c2f", cot=False, initial=InitialState()).prefix == "fleet/a/"


@pytest.mark.parametrize("make, message", [
    (lambda: ServiceConfig(deadline_ms=0), "must be > 0"),
    (lambda: ServiceConfig(plan="beam"), "plan must be one of"),
    (lambda: ServiceConfig(prefix="/"), "prefix must not be empty"),
    (lambda: InitialState(target=None), "exactly one navigation input"),
    (lambda: InitialState(command="turn left"), "exactly one navigation input"),
    (lambda: ZenohOptions(mode="router"), "'peer' or 'client'"),
])
def test_bad_service_settings_say_what_is_wrong(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.fixture()
def served(monkeypatch):
    """linkvla-run --zenoh with serve() replaced: what the service would have been started with."""
    got = {}

    def fake_serve(engine, config):
        got["config"] = config
        return 0

    monkeypatch.setattr(service_module, "serve", fake_serve)
    return got


def test_linkvla_run_forwards_the_frame_mode_inputs_as_the_initial_state(bundles, served):
    assert run_main([str(bundles["int8"]), "--zenoh", "--speed", "5.5", "--command", "turn left", "--instruction",
                     "slow down", "--plan", "ar", "--cot", "--heartbeat-ms", "20"]) == 0
    cfg = served["config"]
    assert cfg.initial == InitialState(speed=5.5, target=None, command="turn left", instruction="slow down")
    assert (cfg.plan, cfg.cot, cfg.heartbeat_ms, cfg.prefix) == ("ar", True, 20.0, "linkvla/car0")
    assert run_main([str(bundles["int8"]), "--zenoh", "--target", "30,-4"]) == 0
    assert served["config"].initial == InitialState(speed=0.0, target=(30.0, -4.0))
    assert run_main([str(bundles["int8"]), "--zenoh"]) == 0
    assert served["config"].initial.target == DEFAULT_TARGET


@pytest.mark.parametrize("flag", [["--json", "plans.jsonl"], ["--overlay", "out"], ["--explain", "plan.json"]])
def test_linkvla_run_refuses_per_frame_file_outputs_with_the_service(bundles, served, flag, capsys):
    with pytest.raises(SystemExit):
        run_main([str(bundles["int8"]), "--zenoh", *flag])
    assert "the service (--zenoh) publishes its plans instead" in capsys.readouterr().err
    assert "config" not in served


def test_linkvla_run_refuses_a_bad_service_setting_before_loading_the_model(served, capsys, tmp_path):
    with pytest.raises(SystemExit):
        run_main([str(tmp_path / "no-bundle"), "--zenoh", "--deadline-ms", "-5"])
    assert "must be > 0" in capsys.readouterr().err


PROFILES = Path(__file__).resolve().parents[2] / "profiles"


def test_the_deadline_comes_from_the_flag_else_the_profile_else_the_default(tmp_path):
    base = (PROFILES / "tiny-2core.toml").read_text()  # no [service] table: its p99 total budget is the deadline
    plain = tmp_path / "plain.toml"
    plain.write_text(base)
    want = Profile.load(plain).p99_ms["total"]

    def deadline(argv):
        return service_config(_parse(argv), plan="c2f", cot=False, initial=InitialState()).deadline_ms

    assert deadline(["--profile", str(plain)]) == want
    assert deadline(["--profile", str(plain), "--deadline-ms", "700"]) == 700.0
    assert deadline([]) == DEADLINE_MS
    own = tmp_path / "own.toml"
    own.write_text(base + "\n[service]\ndeadline_ms = 1234\n")
    assert deadline(["--profile", str(own)]) == 1234.0
    bare = tmp_path / "bare.toml"
    bare.write_text(base.replace("[budget.p99_ms]\ntotal = 60.0\n", ""))
    with pytest.raises(ProfileError, match="neither"):
        deadline(["--profile", str(bare)])
    assert Profile.load(PROFILES / "internvl2-1b-2core.toml").deadline_ms == 6000.0  # the real size says its own


def test_linkvla_run_takes_the_service_deadline_from_a_profile(bundles, served):
    real = PROFILES / "internvl2-1b-2core.toml"
    assert run_main([str(bundles["int8"]), "--zenoh", "--profile", str(real)]) == 0
    assert served["config"].deadline_ms == Profile.load(real).deadline_ms
