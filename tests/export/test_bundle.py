"""Bundles of the embedded default model: contract, per-graph parity, plans, storage, quantization, --check."""

import json
import shutil

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from linkvla.apps.export import main as export_main
from linkvla.core.bundle_format import INT4_BLOCK
from linkvla.export.check import FLOAT_TOLERANCE, QUANT_BOUNDS, UNTRAINED_ACTION_BOUNDS, quant_bounds
from linkvla.export.default_model import default_model
from linkvla.export.generate import generate_ar, generate_c2f
from linkvla.export.graphs import GRAPH_MODULES
from linkvla.runtime import build_prompt
from linkvla.runtime.bundle import Bundle, sha256
from linkvla.runtime.phases import Phases

ORT_TYPES = {"tensor(float)": "float32", "tensor(int64)": "int64"}


@pytest.fixture(scope="module")
def model():
    return default_model()


@pytest.mark.parametrize("recipe", ["float32", "int8", "int4"])
def test_every_graph_file_matches_the_contract_table(bundles, recipe):
    bundle = Bundle.open(bundles[recipe])
    for name, entry in bundle.manifest["graphs"].items():
        sess = ort.InferenceSession(str(bundle.graph_file(name)), providers=["CPUExecutionProvider"])
        for got, want in ((sess.get_inputs(), entry["inputs"]), (sess.get_outputs(), entry["outputs"])):
            assert [(v.name, ORT_TYPES[v.type], v.shape) for v in got] == \
                [(w["name"], w["dtype"], w["shape"]) for w in want], name


def _sessions(bundle_dir):
    b = Bundle.open(bundle_dir)
    return b, {n: ort.InferenceSession(str(b.graph_file(n)), providers=["CPUExecutionProvider"]) for n in b.manifest["graphs"]}


@torch.no_grad()
def test_each_float32_graph_matches_pytorch_on_fresh_inputs(bundles, model):
    m, _ = model
    b, sess = _sessions(bundles["float32"])
    lc, gen = m.cfg.language, torch.Generator().manual_seed(99)
    side = m.cfg.vision.image_size

    def compare(name, args):
        ref = GRAPH_MODULES[name](m)(*args)
        ref = ref if isinstance(ref, tuple) else (ref,)
        names = [i["name"] for i in b.graph_io(name)["inputs"]]
        got = sess[name].run(None, {k: a.numpy() for k, a in zip(names, args, strict=True)})
        for g, r, o in zip(got, ref, b.graph_io(name)["outputs"], strict=True):
            assert g.shape == tuple(r.shape), o["name"]
            if o["dtype"] == "int64":
                np.testing.assert_array_equal(g, r.numpy(), err_msg=o["name"])
            else:
                np.testing.assert_allclose(g, r.numpy(), atol=1e-4, rtol=0, err_msg=o["name"])
                if "logits" in o["name"]:
                    np.testing.assert_array_equal(g.argmax(-1), r.numpy().argmax(-1), err_msg=o["name"])

    for tiles in (1, 3):  # the contract's dynamic tile count
        compare("vision", (torch.randn(tiles, 3, side, side, generator=gen),))
    past = tuple(torch.randn(1, lc.kv_heads, 11, lc.head_dim, generator=gen) for _ in range(2 * lc.layers))
    ids = torch.randint(0, m.layout.vocab_size, (1, 6), generator=gen)
    compare("prefill", (ids, torch.randn(2, lc.hidden, generator=gen), torch.tensor([1, 4]), torch.arange(11, 17)[None], *past))
    compare("refine", (torch.randint(0, m.layout.n_action, (1, 30), generator=gen), torch.arange(11, 41)[None], *past))
    compare("decode", (torch.tensor([[m.layout.path_goal]]), torch.tensor([[11]]), *past))
    no_image, no_rows = (torch.zeros(0, lc.hidden), torch.zeros(0, dtype=torch.int64)), torch.zeros(0, dtype=torch.int64)
    compare("decoder", (ids, torch.randn(2, lc.hidden, generator=gen), torch.tensor([1, 4]), torch.arange(11, 17)[None],
                        torch.tensor([0]), torch.tensor([4, 5]), torch.tensor([5]), *past))  # as prefill
    compare("decoder", (m.layout.action_start + torch.randint(0, m.layout.n_action, (1, 30), generator=gen), *no_image,
                        torch.arange(11, 41)[None], torch.tensor([1]), torch.arange(30), no_rows, *past))  # as refine
    compare("decoder", (torch.tensor([[m.layout.path_goal]]), *no_image, torch.tensor([[11]]), torch.tensor([0]), no_rows,
                        torch.tensor([0]), *past))  # as one decode step


@torch.no_grad()
def test_the_decoder_graph_computes_what_prefill_refine_and_decode_compute(bundles):
    b = Bundle.open(bundles["float32"])
    unified, split = Phases(b, decoder="unified"), Phases(b, decoder="split")
    rng = np.random.default_rng(5)
    ids = rng.integers(0, b.layout.vocab_size, 9)
    image, positions = rng.standard_normal((3, unified.width)).astype(np.float32), np.array([1, 2, 3])
    (g1, l1, c1), (g2, l2, c2) = (p.prefill(ids, image, positions, 0, p.empty_cache()) for p in (unified, split))
    np.testing.assert_allclose(g1, g2, atol=FLOAT_TOLERANCE, rtol=0)
    np.testing.assert_allclose(l1, l2, atol=FLOAT_TOLERANCE, rtol=0)
    coarse = rng.integers(0, b.layout.n_action, 30)
    (t1, a1), (t2, a2) = unified.refine(coarse, np.arange(9, 39), c1), split.refine(coarse, np.arange(9, 39), c2)
    np.testing.assert_array_equal(t1, t2)
    np.testing.assert_allclose(a1, a2, atol=FLOAT_TOLERANCE, rtol=0)
    (d1, k1), (d2, k2) = unified.decode_step(int(ids[0]), 9, c1), split.decode_step(int(ids[0]), 9, c2)
    np.testing.assert_allclose(d1, d2, atol=FLOAT_TOLERANCE, rtol=0)
    for x, y in zip(k1, k2, strict=True):
        np.testing.assert_allclose(x.numpy(), y.numpy(), atol=FLOAT_TOLERANCE, rtol=0)
    assert set(unified.sessions) == {"vision", "decoder"} and set(split.sessions) == {"vision", "prefill", "refine", "decode"}


@pytest.mark.parametrize("case", range(4))
def test_c2f_and_ar_plans_through_onnx_equal_pytorch(bundles, model, case):
    m, _ = model
    b = Bundle.open(bundles["float32"])
    phases = Phases(b)
    rng = np.random.default_rng(case)
    prompt = build_prompt(b.tokenizer(), b.layout, b.codebook, n_image_tokens=m.cfg.tiles_per_frame * m.cfg.tokens_per_tile,
                          speed=float(rng.uniform(0, 20)), target=np.array([[rng.uniform(3, 48), rng.uniform(-20, 20)]]),
                          instruction=[None, "go faster", "stop now", "drive towards the red car"][case])
    side = m.cfg.vision.image_size
    pixels = rng.standard_normal((m.cfg.tiles_per_frame, 3, side, side)).astype(np.float32)
    ref_c2f = generate_c2f(m, torch.from_numpy(pixels), prompt)
    ref_ar = generate_ar(m, torch.from_numpy(pixels), prompt)
    got_c2f = phases.plan_c2f(pixels, prompt.ids, prompt.image_positions)
    got_ar = phases.plan_ar(pixels, prompt.ids, prompt.image_positions)
    np.testing.assert_array_equal(got_c2f.endpoints, ref_c2f.endpoints)
    np.testing.assert_array_equal(got_c2f.coarse, ref_c2f.coarse)
    np.testing.assert_array_equal(got_c2f.tokens, ref_c2f.tokens)
    np.testing.assert_array_equal(got_ar.tokens, ref_ar.tokens)


def test_weights_are_stored_once(bundles, model):
    m, _ = model
    params = sum(p.numel() for p in m.parameters())
    b = Bundle.open(bundles["float32"])
    w = b.manifest["weights"]
    # every parameter once, in float32: small tensors (< 1 KiB: norms, biases) stay inline in the graphs
    assert 0.97 * 4 * params <= w["tensor_bytes"] <= 4 * params
    assert w["references"] > w["unique_tensors"]  # the decoder graphs do share tensors
    assert b.manifest["files"]["weights.bin"]["bytes"] < 1.1 * 4 * params  # three decoder copies would be ~2.4x
    # what stays inside the graph files is small: norms, biases, rotary constants, per graph
    inline = [sum(len(t.raw_data) for t in onnx.load(str(b.graph_file(g)), load_external_data=False).graph.initializer)
              for g in b.manifest["graphs"]]
    assert sum(inline) < 0.05 * 4 * params, inline
    q8 = Bundle.open(bundles["int8"]).manifest["weights"]["tensor_bytes"]
    assert q8 < 0.3 * w["tensor_bytes"]


@pytest.mark.parametrize("recipe", ["int8", "int4"])
def test_quantized_bundles_report_their_deviation_within_the_documented_bounds(bundles, recipe):
    q = Bundle.open(bundles[recipe]).manifest["quantization"]
    assert q["recipe"] == recipe
    dev, bounds = q["golden_deviation_m"], QUANT_BOUNDS[recipe]
    assert q["bounds"] == bounds  # the trained default gets the waypoint bounds, not the random-weight ones
    assert set(dev) == {"c2f", "ar"} and all(d["max"] >= d["mean"] >= 0 for d in dev.values())
    assert q["golden_min_logit_r"] >= bounds["min_logit_r"]
    assert dev["c2f"]["mean"] <= bounds["c2f_mean_m"]
    ops = {k: v for g in q["graphs"].values() for k, v in g["quantized_ops"].items()}
    assert ("MatMulNBits" in ops) == (recipe == "int4") and "MatMulInteger" in ops
    fusions = {k for g in q["graphs"].values() for k in g["fusions"]}
    assert "SkipSimplifiedLayerNormalization" in fusions and q["graphs"]["vision"]["fusions"] == {}  # nncf's own graph


def test_int4_layers_use_the_recipes_block_size(bundles):
    graph = onnx.load(str(bundles["int4"] / "decoder.onnx"), load_external_data=False)
    nbits = [n for n in graph.graph.node if n.op_type == "MatMulNBits"]
    assert nbits, "the int4 decoder graph has no MatMulNBits layer"
    blocks = {a.i for n in nbits for a in n.attribute if a.name == "block_size"}
    assert blocks == {INT4_BLOCK}
    assert f"block {INT4_BLOCK}," in Bundle.open(bundles["int4"]).manifest["quantization"]["description"]


def test_untrained_action_rows_bound_only_their_logits():
    drawn = {"kind": "internvl", "path": "x", "action_rows": "drawn at import (seed 0)"}
    kept = {"kind": "internvl", "path": "x", "action_rows": "from the checkpoint"}
    for recipe in ("int8", "int4"):
        assert UNTRAINED_ACTION_BOUNDS[recipe]["c2f_mean_m"] is None
        for source in ({"kind": "random", "preset": "internvl2-1b"}, drawn):
            assert quant_bounds(recipe, source) == UNTRAINED_ACTION_BOUNDS[recipe]
        for source in ({"kind": "checkpoint", "path": "x"}, kept, {"kind": "default"}):
            assert quant_bounds(recipe, source) == QUANT_BOUNDS[recipe]


def test_float32_bundle_passes_check(bundles, capsys):
    assert export_main(["--check", str(bundles["float32"])]) == 0
    out = capsys.readouterr().out
    assert "tokens identical" in out and "reproduces the golden outputs" in out and out.rstrip().endswith("OK")


def _broken(bundles, tmp_path, change):
    d = tmp_path / "broken"
    shutil.copytree(bundles["float32"], d)
    change(d)
    return d


def _rehash(d, *names):
    manifest = json.loads((d / "bundle.json").read_text())
    for n in names:
        manifest["files"][n] = {"bytes": (d / n).stat().st_size, "sha256": sha256(d / n)}
    (d / "bundle.json").write_text(json.dumps(manifest))


def _flip_byte(d):
    with open(d / "weights.bin", "r+b") as f:
        f.seek(5000)
        byte = f.read(1)
        f.seek(5000)
        f.write(bytes([byte[0] ^ 0x01]))


def _truncate(d):
    with open(d / "weights.bin", "r+b") as f:
        f.truncate(1000)


def _swap_graphs(d):
    shutil.copyfile(d / "decode.onnx", d / "refine.onnx")
    _rehash(d, "refine.onnx")


def _other_model_golden(d):
    golden = dict(np.load(d / "golden.npz"))
    golden["0/c2f_tokens"] = (golden["0/c2f_tokens"] + 1) % 5656
    np.savez(d / "golden.npz", **golden)
    _rehash(d, "golden.npz")


def _edit_manifest(key, value):
    def change(d):
        manifest = json.loads((d / "bundle.json").read_text())
        manifest[key] = value
        (d / "bundle.json").write_text(json.dumps(manifest))
    return change


@pytest.mark.parametrize(
    "change, message",
    [
        (_flip_byte, "weights.bin: SHA-256 differs"),
        (_truncate, "weights.bin: 1000 bytes, expected"),
        (lambda d: (d / "refine.onnx").unlink(), "refine.onnx: missing"),
        (lambda d: (d / "bundle.json").write_text("{not json"), "not valid JSON"),
        (_edit_manifest("bundle_version", 99), "bundle version 99"),
        (_edit_manifest("format", "something-else"), "expected 'linkvla-bundle'"),
        (_swap_graphs, "refine.onnx does not match the contract"),
        (_other_model_golden, "C2F tokens differ from PyTorch"),
    ],
)
def test_check_rejects_a_corrupt_truncated_or_mismatched_bundle(bundles, tmp_path, capsys, change, message):
    d = _broken(bundles, tmp_path, change)
    assert export_main(["--check", str(d)]) == 1
    err = capsys.readouterr().err
    assert "FAILED" in err and message in err, err


def test_cli_bare_quantize_means_int8_and_refuses_to_clobber(tmp_path, capsys, bundles, graph_cache):
    out = tmp_path / "bundle"
    assert export_main(["--quantize", "-o", str(out), "--graph-cache", str(graph_cache)]) == 0
    assert Bundle.open(out).manifest["quantization"]["recipe"] == "int8"
    assert "int8 against PyTorch float32" in capsys.readouterr().out
    assert export_main(["-o", str(out)]) == 1
    assert "--overwrite" in capsys.readouterr().err
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("keep me")
    assert export_main(["-o", str(tmp_path / "notes"), "--overwrite"]) == 1
    assert "not a bundle directory" in capsys.readouterr().err
    assert (tmp_path / "notes" / "a.txt").read_text() == "keep me"
    assert export_main(["-o", str(out), "--overwrite", "--tiles", "1"]) == 0
    assert Bundle.open(out).image["tiles_per_frame"] == 1
