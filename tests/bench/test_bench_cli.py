"""linkvla-bench end to end on the embedded default: every subcommand runs, writes a report whose table is what
it printed (so the docs, which render the committed report, show what the run showed), and checks what its
numbers must hold; bad requests get a clear error."""

from __future__ import annotations

import json
import shutil

import pytest
from linkvla.apps.bench import build_parser, main
from linkvla.bench import SUBCOMMANDS, subcommand, table
from linkvla.core.shipped import DEFAULT_BUNDLE_DIR


def bench(capsys, tmp_path, *argv: str) -> dict:
    """Run `linkvla-bench ARGV`; the report, after checking that its table is what was printed."""
    out = tmp_path / f"{argv[0]}.json"
    capsys.readouterr()
    assert main([*argv, "--report", str(out)]) == 0
    printed = capsys.readouterr().out
    r = json.loads(out.read_text())
    assert r["bench"] == argv[0] and r["command"] == ["linkvla-bench", *argv, "--report", str(out)]
    assert printed.endswith(f"{table(r)}\nreport: {out}\n")  # nncf's log goes to the stdout it found at import
    return r


def test_help_lists_every_subcommand_and_each_takes_the_shared_flags(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert all(name in text for name in SUBCOMMANDS)
    subs = build_parser()._subparsers._group_actions[0].choices
    assert sorted(subs) == sorted(SUBCOMMANDS)
    for name, p in subs.items():
        flags = {o for a in p._actions for o in a.option_strings}
        assert {"--runs", "--threads", "--report"} <= flags, name
        assert subcommand(name).NAME == name


def test_roofline(capsys, tmp_path):
    r = bench(capsys, tmp_path, "roofline", "--runs", "2", "--gemm", "64", "256", "256", "--copy-mb", "8")
    assert r["settings"]["gemm"] == [64, 256, 256] and r["settings"]["runs"] == 2 and r["settings"]["threads"] == 2
    assert r["results"]["gemm_int8_tops"] > 0 and r["results"]["memory_gb_s"] > 0


def test_plans(capsys, tmp_path):
    r = bench(capsys, tmp_path, "plans", "--runs", "2")["results"]
    assert r["c2f_vs_ar"]["c2f_action_ms"] > 0 and set(r["runtime_vs_torch_eager"]) == {
        "encode_image", "prefill_incl_vision", "c2f_plan"}
    mlp = r["mlp_heads"]  # SimLingo's heads on the tiny backbone: "Waypoints:" and <|im_end|>, then the queries
    assert mlp["answer_tokens"] >= 2 and 0 < mlp["action_ms"] < mlp["total_ms"]


def test_prefill_in_chunks_keeps_the_golden_logits(capsys, tmp_path):
    r = bench(capsys, tmp_path, "prefill", str(DEFAULT_BUNDLE_DIR), "--runs", "1", "--chunks", "16", "40",
              "--backends", "onnxruntime")["results"]
    rows = r["prefill_alone"]["rows"]
    assert set(rows) == {"one call", "16-token chunks", "40-token chunks"}
    assert all(row["golden_min_logit_r"] > 0.99 for row in rows.values())  # against PyTorch's logits


def test_pools_plan_the_same_tokens_either_way(capsys, tmp_path):
    r = bench(capsys, tmp_path, "pools", "--runs", "1", "--steps", "2")["results"]
    assert set(r["rows"]) == {"during-run", "never"} and r["same_tokens"] is True
    assert r["rows"]["never"]["decode_step_ms_vs_never"] == 1.0 and r["rows"]["during-run"]["c2f_plan_ms"] > 0


def test_decode_holds_each_cache_length_against_its_floor(capsys, tmp_path):
    r = bench(capsys, tmp_path, "decode", str(DEFAULT_BUNDLE_DIR), "--runs", "1", "--steps", "2", "--cache", "120", "1", "40")
    r = r["results"]
    assert list(r["steps"]) == ["1", "40", "120"]  # sorted
    floors = [s["floor_ms"] for s in r["steps"].values()]
    assert 0 < floors[0] < floors[1] < floors[2]  # a longer cache is more bytes to read
    assert all(s["vs_floor"] == round(s["ms"] / s["floor_ms"], 2) for s in r["steps"].values())
    assert r["fit"]["floor_per_1000_tokens_ms"] > 0 and r["growth"]
    assert r["gemv_chain_ms"] > 0  # timed beside the steps; how they compare is the benchmark's result, not a test's
    assert r["roofline_spread"] >= 0
    grown = [g["long_ms"] - g["short_ms"] for g in r["growth"].values()]
    assert grown == sorted(grown, reverse=True)


def test_decode_needs_two_cache_lengths(capsys, tmp_path):
    assert main(["decode", str(DEFAULT_BUNDLE_DIR), "--cache", "40", "40", "--report", str(tmp_path / "r.json")]) == 2
    assert "at least two different lengths" in capsys.readouterr().err


def test_peers_agree_with_float32_vision(capsys, tmp_path):
    r = bench(capsys, tmp_path, "peers", str(DEFAULT_BUNDLE_DIR), "--runs", "1", "--prompt-tokens", "60")["results"]
    vision = r["vision_2_tiles"]["rows"]
    assert len(vision) == 7 and min(row["r_vs_float32"] for row in vision.values()) > 0.9
    assert {"onnxruntime", "openvino"} == set(r["frame"]) and all("ms" in f for f in r["frame"].values())
    assert r["op_profile"]["decoder"]["total_ms"] > 0
    # a decode step is one token on the 60-token prompt's cache: less work than the prefill that made the cache
    assert 0 < r["op_profile"]["decode_step"]["total_ms"] < r["op_profile"]["decoder"]["total_ms"]


def test_genai_times_ours_without_peers(capsys, tmp_path):
    r = bench(capsys, tmp_path, "genai", str(DEFAULT_BUNDLE_DIR), "--runs", "1")["results"]
    assert list(r["rows"]) == ["ours"]


def test_recipes_profiles_each_recipe(capsys, tmp_path, monkeypatch, bundles):
    from linkvla.runtime.bundle_cache import default_bundle_dir

    monkeypatch.setenv("LINKVLA_CACHE", str(tmp_path / "cache"))
    for recipe in ("float32", "int4"):  # the session's bundles of the default stand in for the cache's
        shutil.copytree(bundles[recipe], default_bundle_dir(recipe))
    r = bench(capsys, tmp_path, "recipes", "--runs", "2")["results"]
    assert list(r) == ["float32", "int8", "int4"]
    assert r["float32"]["deviation_m"]["c2f"]["max"] < 0.01 < r["int4"]["bundle_mb"] < r["float32"]["bundle_mb"]


def test_train(capsys, tmp_path):
    r = bench(capsys, tmp_path, "train", "--runs", "1", "--steps", "2", "--scenes", "4")["results"]
    assert len(r["step_ms"]) == 3 and set(r["pool_ms_per_scene"]) == {"1 worker(s)", "2 worker(s)"}


def test_soak_feeds_the_service_and_counts_what_came_back(capsys, tmp_path):
    r = bench(capsys, tmp_path, "soak", "--rate", "5", "--minutes", "0.2", "--runs", "2")["results"]
    counters = r["summary"]["final_counters"]
    assert counters["frames_in"] > 0 and counters["plans_out"] > 0 and counters["malformed"] == 0
    assert len(r["samples"]) == 2


def test_a_missing_package_names_itself_and_what_to_install(capsys, monkeypatch, tmp_path):
    def needs_openvino(args):
        raise ModuleNotFoundError("No module named 'openvino'", name="openvino")

    monkeypatch.setattr(subcommand("roofline"), "run", needs_openvino)
    assert main(["roofline", "--report", str(tmp_path / "r.json")]) == 2
    err = capsys.readouterr().err
    assert "needs the Python package 'openvino'" in err and "pip install" in err
    assert not (tmp_path / "r.json").exists()


def test_bad_requests_say_what_was_expected(capsys, tmp_path, bundles):
    assert main(["roofline", "--runs", "0"]) == 2
    assert "--runs must be at least 1" in capsys.readouterr().err
    assert main(["peers", str(bundles["float32"]), "--report", str(tmp_path / "p.json")]) == 2
    assert "give a quantized bundle" in capsys.readouterr().err
    assert main(["peers", str(DEFAULT_BUNDLE_DIR), "--skip-vision", "--skip-openvino-decoder",
                 "--prompt-tokens", "20", "--runs", "1"]) == 2
    assert "give at least" in capsys.readouterr().err
    with pytest.raises(KeyError, match="it has roofline, plans"):
        subcommand("nonesuch")
