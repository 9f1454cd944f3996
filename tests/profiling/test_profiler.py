"""Shipped profiles validate; linkvla-profile measures, reports each phase against its floor, and fails by phase."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from linkvla.profiling.profile_budget import check
from linkvla.profiling.profile_spec import Profile, ProfileError
from linkvla.profiling.report import cpu

PROFILES = sorted((Path(__file__).resolve().parents[2] / "profiles").glob("*.toml"))


def test_the_required_profiles_ship():
    assert {"tiny-2core", "internvl2-1b-2core"} <= {p.stem for p in PROFILES}


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.stem)
def test_every_shipped_profile_validates_and_says_where_its_numbers_come_from(path):
    profile = Profile.load(path)
    assert profile.name == path.stem and profile.threads == 2
    assert profile.p50_ms or profile.p99_ms or profile.vs_floor
    assert path.read_text().lstrip().startswith("#")  # the comment that sources the budgets


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace('quantization = "int8"', 'quantization = "fp8"'), "quantization must be one of"),
    (lambda t: t.replace("action = 5.0", "actoin = 5.0"), "unknown phase 'actoin'"),
    (lambda t: t.replace("total = 20.0", "total = -1"), "positive number"),
    (lambda t: t.replace("[deployment]", "[deploy]"), "lacks 'deployment'"),
    (lambda t: t + "\n[[broken", "cannot read profile"),
    (lambda t: t.replace("[deployment]", "[deployment]\nprefill_chunk = 8"), "prefill_chunk must be 0"),
    (lambda t: t.replace("[deployment]", "[deployment]\nprefill_chunk = \"all\""), "prefill_chunk must be an integer"),
    (lambda t: t + "\n[budget.vs_floor]\npreprocess = 2.0\n", "'preprocess', which has no floor"),
    (lambda t: t + "\n[budget.vs_floor]\naction = 0.9\n", "a number >= 1"),
    (lambda t: t.replace("[deployment]", "[deployment]\nspin = \"always\""), "spin must be one of"),
])
def test_bad_profiles_name_the_field(tmp_path, edit, message):
    bad = tmp_path / "bad.toml"
    bad.write_text(edit((Path(PROFILES[0]).parent / "tiny-2core.toml").read_text()))
    with pytest.raises(ProfileError, match=message):
        Profile.load(bad)


def test_prefill_chunk_zero_means_one_call_and_absent_means_the_runtime_default(tmp_path):
    from linkvla.runtime.phases import DEFAULT_PREFILL_CHUNK

    text = (Path(PROFILES[0]).parent / "tiny-2core.toml").read_text()
    assert "prefill_chunk" not in text
    (tmp_path / "a.toml").write_text(text)
    (tmp_path / "b.toml").write_text(text.replace("[deployment]", "[deployment]\nprefill_chunk = 0"))
    assert Profile.load(tmp_path / "a.toml").prefill_chunk == DEFAULT_PREFILL_CHUNK
    assert Profile.load(tmp_path / "b.toml").prefill_chunk is None


def test_check_names_each_exceeded_budget():
    profile = Profile(name="t", threads=2, model="default", quantization="int8", tiles_per_frame=2, plan="c2f",
                      commentary=False, p50_ms={"refine": 1.0, "total": 10.0}, p99_ms={"decode": 5.0},
                      peak_rss_vs_bundle=1.3)
    report = {"phases_ms": {"refine": {"p50": 2.5, "p99": 3.0}, "total": {"p50": 9.0, "p99": 12.0}},
              "peak_rss_mb": 140.0, "bundle_mb": 100.0}
    assert check(profile, report) == ["refine p50 2.50 ms > budget 1 ms (2.5x)",
                                      "decode: budgeted but not measured in a c2f plan",
                                      "peak RSS 140 MB > 1.3 x bundle (100 MB)"]


def test_check_holds_each_phase_to_its_multiple_of_the_floor():
    profile = Profile(name="t", threads=2, model="default", quantization="int8", tiles_per_frame=2, plan="c2f",
                      commentary=False, vs_floor={"action": 1.3, "prefill": 1.3, "total": 1.2})
    report = {"phases_ms": {"action": {"p50": 54.0}, "prefill": {"p50": 100.0}, "total": {"p50": 130.0}},
              "floors_ms": {"action": 18.0, "prefill": 80.0, "total": 110.0},
              "vs_floor": {"action": 3.0, "prefill": 1.25, "total": 1.182}, "peak_rss_mb": 1.0, "bundle_mb": 1.0}
    assert check(profile, report) == ["action p50 54.00 ms = 3.00x its floor 18.00 ms > budget 1.3x (2.31x over)"]
    bare = {**report, "floors_ms": {}, "vs_floor": {}, "no_floors": "no onnx here"}
    assert check(profile, bare)[0] == "action: budgeted against its floor, but this run has no floors (no onnx here)"


def test_tiny_profile_runs_and_reports(bundles, tmp_path):
    """The profile in a fresh process, as a user would run it. Whether this noisy, shared machine meets the
    budget is a benchmark result (docs/performance.md), not a test outcome: the test checks that the verdict
    and the exit code agree with the report."""
    report = tmp_path / "tiny.json"
    out = subprocess.run([sys.executable, "-m", "linkvla.apps.profile", str(PROFILES[-1].parent / "tiny-2core.toml"),
                          "--bundle", str(bundles["int8"]), "--frames", "50", "--report", str(report)],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    r = json.loads(report.read_text())
    if r["budget_failures"]:
        assert out.returncode == 1 and "over budget" in out.stderr
    else:
        assert out.returncode == 0 and "tiny-2core: within budget" in out.stdout, out.stdout + out.stderr
    assert r["frames"] == 50 and len(r["cores"]) == 2
    assert {"p50", "p90", "p99"} == set(r["phases_ms"]["total"]) and r["phases_ms"]["action"]["p50"] > 0
    assert r["throughput_gops"]["prefill"] > 0 and report.with_suffix(".png").stat().st_size > 10_000
    # the roofline measured first on the same cores, and every floored phase's ratio is its p50 over its floor
    assert r["roofline"]["int8_tops"] > 0 and set(r["floors_ms"]) == {"encode_image", "prefill", "refine", "action", "total"}
    # probed before and after the frames; the floors count the mean of the two
    a, b = r["roofline_probes"]
    assert r["roofline"]["int8_tops"] == pytest.approx((a["int8_tops"] + b["int8_tops"]) / 2) and r["roofline_spread"] >= 0
    assert all(r["vs_floor"][k] == round(r["phases_ms"][k]["p50"] / f, 3) >= 1 for k, f in r["floors_ms"].items())
    assert r["command"][:2] == ["linkvla-profile", str(PROFILES[-1].parent / "tiny-2core.toml")] and r["versions"]
    # the prompt it planned with, counted: the image tokens, then the text of FRAME_INPUTS in the bundle's tokens
    from linkvla.profiling.profile_run import FRAME_INPUTS
    from linkvla.runtime import Engine

    engine = Engine.load(bundles["int8"], threads=1)
    text = engine.tokenizer.encode(f"Instruction: {FRAME_INPUTS['instruction']}.", add_special_tokens=False).ids
    assert engine.n_image_tokens + len(text) < r["prompt_tokens"] < engine.n_image_tokens + 60
    assert f"prompt {r['prompt_tokens']} tokens" in out.stdout
    assert r["cpu"] == cpu() and f"cpu {r['cpu']['model']}" in out.stdout


def test_the_cpu_is_named_with_the_instruction_sets_that_decide_the_kernels(tmp_path):
    info = tmp_path / "cpuinfo"
    core = "processor\t: {i}\nmodel name\t: Example Xeon @ 2.0GHz\nflags\t\t: fpu sse2 avx2 avx512f amx_int8 avx512_vnni\n\n"
    info.write_text(core.format(i=0) + core.format(i=1))
    assert cpu(info) == {"model": "Example Xeon @ 2.0GHz", "flags": ["avx2", "avx512f", "avx512_vnni", "amx_int8"]}
    assert cpu(tmp_path / "absent") == {"model": "unknown (no /proc/cpuinfo)", "flags": []}


def test_an_impossible_budget_fails_naming_the_phase(bundles, tmp_path):
    strict = tmp_path / "strict.toml"
    strict.write_text((PROFILES[-1].parent / "tiny-2core.toml").read_text().replace("prefill = 5.0", "prefill = 0.0001"))
    out = subprocess.run([sys.executable, "-m", "linkvla.apps.profile", str(strict), "--bundle", str(bundles["int8"]),
                          "--frames", "5", "--report", str(tmp_path / "s.json")],
                         capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert out.returncode == 1 and "over budget: prefill p50" in out.stderr


def test_without_matplotlib_the_chart_is_left_out_saying_so(monkeypatch, tmp_path, capsys):
    from linkvla.profiling.profiler import write_chart

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # a runtime-only install: the import fails
    monkeypatch.delitem(sys.modules, "linkvla.profiling.profile_chart", raising=False)
    assert write_chart({"phases_ms": {}}, tmp_path / "r.png") is None
    assert "no chart" in capsys.readouterr().err and not (tmp_path / "r.png").exists()


def test_a_roofline_report_stands_in_for_the_probe_only_on_its_own_cpu(bundles, tmp_path):
    from linkvla.apps.profile import main

    roof = tmp_path / "roofline.json"
    here = cpu()
    roof.write_text(json.dumps({"bench": "roofline", "cpu": here, "results": {
        "gemm_float32_tops": 0.2, "gemm_int8_tops": 0.4, "memory_gb_s": 20.0}}))
    tiny = str(PROFILES[-1].parent / "tiny-2core.toml")
    out = tmp_path / "r.json"
    main([tiny, "--bundle", str(bundles["int8"]), "--frames", "3", "--warmup", "1", "--roofline", str(roof),
          "--report", str(out)])
    r = json.loads(out.read_text())
    assert r["roofline"] == {"float32_tops": 0.2, "int8_tops": 0.4, "memory_gb_s": 20.0,
                             "openvino_float_tops": None, "openvino_int8_tops": None}
    assert r["roofline_spread"] == 0.0  # one report stands for both probes
    # a profile with its vision graph on OpenVINO is held to OpenVINO's rates, which this report does not have
    assert main([tiny, "--bundle", str(bundles["int8"]), "--frames", "1", "--roofline", str(roof),
                 "--vision-backend", "openvino"]) == 2
    roof.write_text(json.dumps({"bench": "roofline", "cpu": {"model": "Another CPU", "flags": []}, "results": {
        "gemm_float32_tops": 0.2, "gemm_int8_tops": 0.4, "memory_gb_s": 20.0}}))
    assert main([tiny, "--bundle", str(bundles["int8"]), "--frames", "1", "--roofline", str(roof)]) == 2
    roof.write_text(json.dumps({"bench": "plans", "results": {}}))
    assert main([tiny, "--bundle", str(bundles["int8"]), "--frames", "1", "--roofline", str(roof)]) == 2


def test_without_onnx_the_profile_reports_no_floors_and_says_why(monkeypatch, capsys):
    from linkvla.profiling import profiler

    real_run = subprocess.run

    def child_without_onnx(argv, **kw):  # the probe's child process as a runtime-only install runs it
        return real_run([argv[0], "-c", "import sys; sys.modules['onnx'] = None\n" + argv[2]], **kw)

    monkeypatch.setattr(profiler.subprocess, "run", child_without_onnx)
    reason = profiler.measured_roofline(1)
    assert "needs the 'onnx' package" in reason and "--roofline REPORT" in reason
    assert "no floors" in capsys.readouterr().err


def test_an_mlp_head_bundle_profiles_with_its_own_phases(simlingo, tmp_path):
    """SimLingo's bundle (tests/conftest.py) through linkvla-profile: its answer and drive phases, each against its floor."""
    toml = tmp_path / "simlingo.toml"
    toml.write_text('name = "simlingo-tiny"\n\n[deployment]\nthreads = 2\nmodel = "default"\nquantization = "int8"\n'
                    'tiles_per_frame = 2\nplan = "mlp"\ncommentary = false\n')
    report = tmp_path / "simlingo.json"
    out = subprocess.run([sys.executable, "-m", "linkvla.apps.profile", str(toml), "--bundle", str(simlingo.bundles["int8"]),
                          "--frames", "5", "--report", str(report)], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    r = json.loads(report.read_text())
    assert {"answer", "drive", "action"} <= set(r["phases_ms"]) and r["answer_tokens"] >= 1
    assert set(r["floors_ms"]) == {"encode_image", "prefill", "answer", "drive", "action", "total"}
    assert all(r["vs_floor"][k] >= 1 for k in r["floors_ms"])
    toml.write_text(toml.read_text().replace('plan = "mlp"', 'plan = "c2f"'))
    out = subprocess.run([sys.executable, "-m", "linkvla.apps.profile", str(toml), "--bundle", str(simlingo.bundles["int8"]),
                          "--frames", "2"], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert out.returncode != 0 and "does not fit the bundle's mlp head" in out.stderr
