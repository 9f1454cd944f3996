"""A phase's floor: its work counted from the bundle's dimensions, against a hand count for the tiny preset and
against PyTorch's own FLOP counter on the reference model; the floor's arithmetic by hand."""

from __future__ import annotations

import json

import pytest
from linkvla.core.shipped import DEFAULT_BUNDLE_DIR
from linkvla.profiling.floors import Roofline, Work, floor_ms, floors, phase_work, weight_bytes

TINY = json.loads((DEFAULT_BUNDLE_DIR / "bundle.json").read_text())  # the tiny preset, int8


def test_the_tiny_presets_work_by_hand():
    # tiny: tiles of 112 px, patch 14 -> t = 1 + 8^2 = 65 tokens; d = 64, f = 128, 2 blocks; a = 64, I = 128,
    # 2 layers, 4 heads, 2 kv heads -> kv = 32; K' = 5,656 + 2 = 5,658 action rows, V_t = 512; 2 tiles
    w = phase_work(TINY, prompt_tokens=80)
    # vision, a tile: patch Conv 2*64*588*64 = 4,816,896; blocks 2 * 2*65*(4*64^2 + 2*64*128) = 8,519,680;
    # projector on 16 rows 2*16*(4*64*64 + 64^2) = 655,360 -> 13,991,936 a tile, two tiles
    assert w["encode_image"].linear_flops == 2 * 13_991_936
    assert w["encode_image"].attn_flops == 2 * 2 * 4 * 65 * 65 * 64  # 4,326,400
    # weights 3*196*64 + 2*(4*64^2 + 2*64*128) + 4*64*64 + 64^2 = 123,648 at 1 byte, read once a tile
    assert w["encode_image"].bytes == 2 * 123_648
    # decoder layers: w_l = 2 * (2*64^2 + 2*64*32 + 3*64*128) = 73,728 weights
    # prefill of 80 tokens (one chunk): 2*80*w_l + the heads on the 2 goal rows (K') and on the last row, whose
    # unified logits take both heads (V_t + K'): 2*64*(2*5658 + 512 + 5658)
    assert w["prefill"].linear_flops == 2 * 80 * 73_728 + 2 * 64 * (2 * 5658 + 512 + 5658)  # 14,034,688
    assert w["prefill"].attn_flops == 2 * 4 * 80 * 80 * 64  # 3,276,800
    # bytes: the layers once, the cache of 80 rows (k and v, 2 layers, 32 wide, float32), both heads once
    assert w["prefill"].bytes == 73_728 + 2 * 2 * 32 * 80 * 4 + 64 * (5658 + 512)  # 509,568
    # refine: 30 rows on the 80 cached: 2*30*w_l + the action head on 30 rows; attention 30 x 110
    assert w["refine"].linear_flops == 2 * 30 * 73_728 + 2 * 64 * 30 * 5658  # 26,150,400
    assert w["refine"].attn_flops == 2 * 4 * 30 * 110 * 64
    assert w["refine"].bytes == 73_728 + 2 * 2 * 32 * 110 * 4 + 64 * 5658


def test_the_count_is_what_pytorch_counts_on_the_reference_model():
    # an independent count: torch's FlopCounterMode over the reference model's own forward passes, which are
    # what the graphs are exported from (vision: both tiles; the decoder layers: an 80-token causal run)
    import torch
    from linkvla.export import LinkVLA, init_weights, preset
    from torch.utils.flop_counter import FlopCounterMode

    model = init_weights(LinkVLA(preset("tiny")), seed=0).eval()
    w = phase_work(TINY, prompt_tokens=80, prefill_chunk=None)
    with torch.no_grad():
        with FlopCounterMode(display=False) as vision:
            model.vision(torch.zeros(2, 3, 112, 112))
        embeds = torch.zeros(1, 80, 64)
        with FlopCounterMode(display=False) as layers:
            model.run(embeds, 0, model.decoder.empty_cache(1, embeds.dtype))
        with FlopCounterMode(display=False) as heads:
            model.action_logits(torch.zeros(1, 2, 64))
            model.head_text(torch.zeros(1, 1, 64))
            model.head_action(torch.zeros(1, 1, 64))
    assert vision.get_total_flops() == w["encode_image"].linear_flops + w["encode_image"].attn_flops
    assert layers.get_total_flops() + heads.get_total_flops() == w["prefill"].linear_flops + w["prefill"].attn_flops


def test_chunks_split_the_prompt_as_the_runtime_does():
    # 548 tokens in 288-token chunks: 288 on an empty cache, then 260 on 288 (runtime/phases.py chunk_bounds)
    one, chunked = phase_work(TINY, 548, None)["prefill"], phase_work(TINY, 548, 288)["prefill"]
    assert chunked.linear_flops == one.linear_flops
    assert chunked.attn_flops == 2 * 4 * (288 * 288 + 260 * 548) * 64 < one.attn_flops == 2 * 4 * 548 * 548 * 64
    assert chunked.bytes == one.bytes + 73_728 + 2 * 2 * 32 * 288 * 4  # the layers and the first cache read again


def test_bytes_a_weight_follow_the_recipe():
    assert weight_bytes("float32") == (4.0, 4.0, 4.0) and weight_bytes("int8") == (1.0, 1.0, 1.0)
    assert weight_bytes("int4") == (1.0, 0.75, 1.0)  # 4 bits and a float32 scale per 16 weights
    with pytest.raises(ValueError, match="recipes are float32, int8, int4"):
        weight_bytes("int2")


def test_a_floor_is_the_slower_of_compute_and_memory():
    roof = Roofline(float32_tops=0.5, int8_tops=2.0, memory_gb_s=10.0)
    # 1e12 int8 FLOPs at 2 TOP/s = 500 ms, plus 1e11 float32 attention FLOPs at 0.5 = 200 ms; 1 GB at 10 GB/s = 100 ms
    assert floor_ms(Work(1e12, 1e11, 1e9), roof, quantized=True) == pytest.approx(700.0)
    assert floor_ms(Work(1e12, 1e11, 1e9), roof, quantized=False) == pytest.approx(2200.0)  # all at float32's rate
    assert floor_ms(Work(1e9, 0.0, 1e10), roof, quantized=True) == pytest.approx(1000.0)  # bound by memory
    f = floors(phase_work(TINY, 80, 288), roof, quantized=True)
    assert f["action"] == f["refine"] and f["total"] == pytest.approx(f["encode_image"] + f["prefill"] + f["refine"])


def test_the_vision_graph_on_openvino_is_held_to_openvinos_rates():
    roof = Roofline(float32_tops=0.5, int8_tops=2.0, memory_gb_s=20.0, openvino_float_tops=0.05, openvino_int8_tops=0.1)
    work = phase_work(TINY, 80, 288)
    ort, ov = floors(work, roof, quantized=True), floors(work, roof, quantized=True, vision_engine="openvino")
    # the tiny frame's vision by hand (test_the_tiny_presets_work_by_hand): 27,983,872 int8 FLOPs at 0.1 TOP/s,
    # 4,326,400 attention FLOPs at 0.05 = 0.2798 + 0.0865 ms, above 247,296 bytes at 20 GB/s (0.0124 ms)
    assert ov["encode_image"] == pytest.approx(0.27983872 + 0.086528)
    assert ort["encode_image"] == pytest.approx(0.27983872 / 20 + 0.086528 / 10)
    assert all(ov[k] == ort[k] for k in ("prefill", "refine", "decode_step"))  # the decoder stays on onnxruntime
    assert ov["total"] == pytest.approx(ov["encode_image"] + ov["prefill"] + ov["refine"])
    with pytest.raises(ValueError, match="no OpenVINO rates: measure it with openvino installed"):
        floors(work, Roofline(0.5, 2.0, 20.0), quantized=True, vision_engine="openvino")


def test_two_probes_bracket_a_run_by_their_mean_and_their_largest_relative_difference():
    from linkvla.profiling.floors import bracket

    before = Roofline(float32_tops=0.2, int8_tops=0.4, memory_gb_s=20.0)
    after = Roofline(float32_tops=0.2, int8_tops=0.5, memory_gb_s=22.0)
    mean, spread = bracket(before, after)
    # int8 moved 0.4 -> 0.5, a quarter of the lower; memory 10 %
    assert mean == Roofline(0.2, 0.45, 21.0) and spread == pytest.approx(0.25)
    with_ov = Roofline(0.2, 0.4, 20.0, openvino_float_tops=0.1, openvino_int8_tops=0.1)
    mean, spread = bracket(with_ov, Roofline(0.2, 0.4, 20.0, openvino_float_tops=0.1, openvino_int8_tops=0.15))
    assert mean.openvino_int8_tops == pytest.approx(0.125) and spread == pytest.approx(0.5)
    assert bracket(before, before) == (before, 0.0)


def test_an_mlp_head_bundles_work_by_hand(simlingo):
    # the SimLingo-layout fixture (tests/export/simlingo_layout.py), int8: a = 32, I = 64, 2 layers, 4 heads, 2 kv heads
    # -> kv = 16; text head V = 300 rows. w_l = 2 * (2*32^2 + 2*32*16 + 3*32*64) = 18,432 weights
    manifest = json.loads((simlingo.bundles["int8"] / "bundle.json").read_text())
    w = phase_work(manifest, prompt_tokens=20, answer_tokens=3)
    assert set(w) == {"encode_image", "prefill", "answer", "drive"}
    # the prompt in one call, the text head on its last row
    assert w["prefill"].linear_flops == 2 * 20 * 18_432 + 2 * 32 * 300
    assert w["prefill"].attn_flops == 2 * 4 * 20 * 20 * 32
    assert w["prefill"].bytes == 18_432 + 2 * 2 * 16 * 20 * 4 + 32 * 300
    # three answer steps on 20, 21, 22 cached tokens, each the layers and the text head on one row
    assert w["answer"].linear_flops == 3 * (2 * 18_432 + 2 * 32 * 300)
    assert w["answer"].attn_flops == sum(2 * 4 * (20 + k + 1) * 32 for k in range(3))
    assert w["answer"].bytes == sum(18_432 + 2 * 2 * 16 * (20 + k + 1) * 4 + 32 * 300 for k in range(3))
    # the 30 queries after prompt and answer (23 cached)
    assert w["drive"].linear_flops == 2 * 30 * 18_432 and w["drive"].attn_flops == 2 * 4 * 30 * 53 * 32
    roof = Roofline(float32_tops=1.0, int8_tops=2.0, memory_gb_s=10.0)
    out = floors(w, roof, quantized=True)
    assert out["action"] == out["answer"] + out["drive"] and out["total"] == out["encode_image"] + out["prefill"] + out["action"]
