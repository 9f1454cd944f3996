"""linkvla-profile --tune on the embedded default: it tries each knob on this CPU, writes the fastest as a profile
that loads with the source's budgets and the winner's numbers, says what it could not try, and linkvla-run
--profile runs with what it wrote."""

from __future__ import annotations

import importlib.util
import tomllib
from pathlib import Path

import pytest
from linkvla.core.shipped import DEFAULT_BUNDLE_DIR
from linkvla.profiling import tune
from linkvla.profiling.profile_spec import Profile
from linkvla.profiling.report import ISA_FLAGS, cpu
from linkvla.sim.render import road_frame

TINY = Path(__file__).resolve().parents[2] / "profiles" / "tiny-2core.toml"


@pytest.fixture(scope="module")
def tuning():
    return tune.tune(Profile.load(TINY), DEFAULT_BUNDLE_DIR, road_frame(0.002), frames=2)


def test_each_knob_is_tried_one_at_a_time_and_the_fastest_kept(tuning):
    tried = {(t.threads, t.vision_backend, t.prefill_chunk) for t in tuning.trials}
    # threads first, the rest as the profile has them; its 288-token chunk is one call for the 80-token prompt,
    # and is tried as that, once
    assert {(1, "onnxruntime", None), (2, "onnxruntime", None)} <= tried and all(c is None for _, _, c in tried)
    # the pools' spinning last, both ways, at the best of the rest; the profile's own setting until then
    best = tuning.best
    spins = [t.spin for t in tuning.trials if (t.threads, t.vision_backend, t.prefill_chunk)
             == (best.threads, best.vision_backend, best.prefill_chunk)]
    assert sorted(spins) == ["during-run", "never"]
    assert {t.spin for t in tuning.trials[:-1]} == {"during-run"}  # tiny-2core.toml leaves spin at its default
    stage = [t for t in tuning.trials if t.threads == tuning.best.threads]
    if importlib.util.find_spec("openvino") is not None:
        assert (tuning.best.threads, "openvino", None) in tried
    assert tuning.best in tuning.trials
    # the tiny prompt (80 tokens) is shorter than every chunk: one call is tried, and it says why no chunk was
    assert (tuning.best.threads, tuning.best.vision_backend, None) in tried
    assert any("prefill chunks" in why for why in tuning.left_out)
    assert tuning.best.p50_ms == min(t.p50_ms for t in stage if t.vision_backend == tuning.best.vision_backend)


def test_the_written_profile_loads_with_the_winners_settings_and_the_sources_budgets(tuning, tmp_path):
    source = Profile.load(TINY)
    out = tmp_path / "tuned.toml"
    out.write_text(tune.profile_toml(tune.tuned_profile(source, tuning), tuning, TINY))
    tuned = Profile.load(out)
    best = tuning.best
    assert (tuned.threads, tuned.vision_backend, tuned.prefill_chunk, tuned.spin) == (
        best.threads, best.vision_backend, best.prefill_chunk, best.spin)
    assert (tuned.p50_ms, tuned.p99_ms, tuned.peak_rss_vs_bundle, tuned.vs_floor) == (
        source.p50_ms, source.p99_ms, source.peak_rss_vs_bundle, source.vs_floor)
    assert tuned.name == "tiny-2core-tuned"
    assert tuned.deadline_ms == round(best.p99_ms * tune.DEADLINE_MARGIN, 1) > best.p99_ms  # not stale at its p99
    measured = tomllib.loads(out.read_text())["measured"]  # what linkvla-drive --latency reads
    here = cpu()
    assert measured == {"total_p50_ms": best.p50_ms, "total_p99_ms": best.p99_ms,
                        "cpu": f"{here['model']} ({', '.join(here['flags']) or 'none of ' + ', '.join(ISA_FLAGS)})"}
    assert all(t.settings() in out.read_text() for t in tuning.trials)


def test_without_openvino_it_tunes_what_is_there_and_says_so(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(tune.importlib.util, "find_spec", lambda name: None if name == "openvino" else real(name))
    t = tune.tune(Profile.load(TINY), DEFAULT_BUNDLE_DIR, road_frame(0.002), frames=1)
    assert {x.vision_backend for x in t.trials} == {"onnxruntime"}
    assert any("OpenVINO" in why and "not installed" in why for why in t.left_out)


def test_linkvla_run_takes_its_settings_from_the_profile_unless_a_flag_says_otherwise(tuning, tmp_path):
    from linkvla.apps.run import _parser, deployment

    out = tmp_path / "tuned.toml"
    source = Profile.load(TINY)
    tuned = tune.tuned_profile(source, tuning)
    out.write_text(tune.profile_toml(tuned, tuning, TINY))
    parse = _parser().parse_args
    assert deployment(parse(["--profile", str(out)])) == (tuned.threads, tuned.vision_backend, tuned.prefill_chunk,
                                                          tuned.spin)
    other = "never" if tuned.spin == "during-run" else "during-run"
    assert deployment(parse(["--profile", str(out), "--threads", "3", "--vision-backend", "onnxruntime",
                             "--prefill-chunk", "0", "--spin", other])) == (3, "onnxruntime", None, other)
    assert deployment(parse([])) == (2, "onnxruntime", 288, "during-run")  # no profile: the runtime's defaults


def test_the_cli_writes_the_tuned_profile_and_linkvla_run_plans_with_it(tmp_path, capsys):
    import json

    from linkvla.apps import profile as profiler
    from linkvla.apps import run as cli

    out = tmp_path / "tuned.toml"
    assert profiler.main([str(TINY), "--tune", "--frames", "1", "-o", str(out)]) == 0
    printed = capsys.readouterr()
    assert "<- fastest" in printed.out and f"tuned profile: {out}" in printed.out
    assert "not tried: prefill chunks" in printed.err
    frame = tmp_path / "frame.png"
    import cv2

    cv2.imwrite(str(frame), road_frame(0.002))
    assert cli.main(["--image", str(frame), "--profile", str(out)]) == 0
    plan = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(plan["path"]) == 20


def test_tune_without_an_output_path_says_what_to_give(capsys):
    from linkvla.apps import profile as profiler

    assert profiler.main([str(TINY), "--tune"]) == 2
    assert "-o TUNED_TOML" in capsys.readouterr().err
