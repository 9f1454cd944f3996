"""The calibrated static-int8 vision graph of a quantized bundle (export/quantize.py)."""

import numpy as np
import onnx
import pytest
from linkvla.export.bundle import CALIBRATION_FRAMES, calibration_tiles
from linkvla.export.quantize import apply
from linkvla.runtime.bundle import Bundle
from linkvla.sim.scene import MODES
from linkvla.sim.seeds import HELD_OUT_SEED, calibration_scenes


def _producers(model: onnx.ModelProto) -> dict[str, onnx.NodeProto]:
    return {o: n for n in model.graph.node for o in n.output}


@pytest.mark.parametrize("recipe", ["int8", "int4"])
def test_the_vision_graph_quantizes_every_linear_layer_statically_and_leaves_attention_float(bundles, recipe):
    b = Bundle.open(bundles[recipe])
    model = onnx.load(str(b.graph_file("vision")), load_external_data=False)
    ops = {n.op_type for n in model.graph.node}
    assert "DynamicQuantizeLinear" not in ops and "MatMulInteger" not in ops  # nothing quantized per call
    made_by = _producers(model)
    layers = b.manifest["model"]["vision"]["layers"]
    int8_weights = {t.name for t in model.graph.initializer if t.data_type == onnx.TensorProto.INT8}
    linear, attention = [], []
    for node in (n for n in model.graph.node if n.op_type in ("MatMul", "Gemm")):
        activation, weight = (made_by.get(i) for i in node.input[:2])
        dequantized = [p is not None and p.op_type == "DequantizeLinear" for p in (activation, weight)]
        assert dequantized in ([True, True], [False, False]), f"{node.name}: one operand int8, one float"
        (linear if dequantized[0] else attention).append(node.name)
        if dequantized[0]:
            assert made_by[activation.input[0]].op_type == "QuantizeLinear", node.name  # a calibrated, fixed scale
            assert weight.input[0] in int8_weights, node.name
    assert len(linear) == 4 * layers + 2  # qkv, proj, fc1, fc2 a block; the projector's two
    assert len(attention) == 2 * layers  # QK^T and softmax . V of each block, float


def test_calibration_frames_are_training_scenes_of_every_family_and_recorded(bundles):
    scenes = calibration_scenes(CALIBRATION_FRAMES)  # the default's own frames: with 4, no object nor stop was among them
    assert all(s.seed < HELD_OUT_SEED for s in scenes)  # never a held-out (evaluation, golden, demo) scene
    assert {s.mode for s in scenes} == set(MODES)
    b = Bundle.open(bundles["int8"])
    calibration = b.manifest["quantization"]["calibration"]
    assert calibration["frames"] == CALIBRATION_FRAMES
    assert calibration["tiles"] == CALIBRATION_FRAMES * b.manifest["image"]["tiles_per_frame"]
    assert "calibration" not in Bundle.open(bundles["float32"]).manifest["quantization"]


def test_calibration_tiles_are_preprocessed_frames():
    from linkvla.export.default_model import default_model

    cfg = default_model()[0].cfg
    tiles = calibration_tiles(cfg, frames=2)
    assert len(tiles) == 2 * cfg.tiles_per_frame
    assert all(t.shape == (3, cfg.vision.image_size, cfg.vision.image_size) and t.dtype == np.float32 for t in tiles)
    assert np.abs(np.mean(tiles)) < 3 and np.std(tiles) > 0.1  # normalised pixels, not raw bytes or zeros


def test_a_quantized_vision_graph_needs_its_calibration_tiles(tmp_path):
    with pytest.raises(ValueError, match="calibration tiles"):
        apply("int8", "vision", tmp_path / "vision.onnx", tmp_path, heads=1, hidden=1, head_widths=set())


def _scales(bundle_dir) -> dict[str, np.ndarray]:
    """The activation scales of a vision graph: the scale input of each QuantizeLinear."""
    from onnx import numpy_helper

    model = onnx.load(str(bundle_dir / "vision.onnx"))  # its weights resolve against weights.bin beside it
    inits = {t.name: t for t in model.graph.initializer}
    consts = {n.output[0]: n.attribute[0].t for n in model.graph.node if n.op_type == "Constant"}
    return {n.name: numpy_helper.to_array(inits.get(n.input[1]) or consts[n.input[1]])
            for n in model.graph.node if n.op_type == "QuantizeLinear"}


def test_export_calibrates_on_the_users_frames(bundles, graph_cache, tmp_path, capsys):
    import cv2
    from linkvla.apps.export import main as export_main
    from linkvla.sim.render import render
    from linkvla.sim.scene import sample_scene

    frames = tmp_path / "frames"
    frames.mkdir()
    # a user's frames like the ones the model will see: other scenes of every family than the default's (plain
    # roads alone, without the objects and stop lines the default looks at, fail its golden check at int8)
    for i, mode in enumerate(MODES):
        cv2.imwrite(str(frames / f"{i}.png"), render(sample_scene(100 + i, mode)))
    (frames / "notes.txt").write_text("not a frame")  # other files in the folder are not frames
    out = tmp_path / "bundle"
    assert export_main(["--quantize", "--calibration", str(frames), "-o", str(out), "--graph-cache", str(graph_cache)]) == 0, \
        capsys.readouterr().err
    b = Bundle.open(out)
    calibration = b.manifest["quantization"]["calibration"]
    assert calibration["frames"] == len(MODES) and calibration["tiles"] == len(MODES) * b.manifest["image"]["tiles_per_frame"]
    assert "--calibration" in calibration["source"]
    ours, default = _scales(out), _scales(bundles["int8"])
    assert ours.keys() == default.keys() and any(not np.allclose(ours[k], default[k]) for k in ours)


@pytest.mark.parametrize("case, message", [
    ("empty", "no .png, .jpg, .jpeg files"),
    ("broken", "cannot decode"),
    ("float32", "apply to a quantized bundle"),
    ("missing", "not a directory"),
])
def test_export_refuses_calibration_frames_it_cannot_use(tmp_path, capsys, case, message):
    from linkvla.apps.export import main as export_main

    frames = tmp_path / "frames"
    if case != "missing":
        frames.mkdir()
    if case == "broken":
        (frames / "0.png").write_bytes(b"not a png")
    if case == "float32":
        import cv2
        from linkvla.sim.render import road_frame

        cv2.imwrite(str(frames / "0.png"), road_frame(0.0))
    args = ["--calibration", str(frames), "-o", str(tmp_path / "bundle")] + ([] if case == "float32" else ["--quantize"])
    assert export_main(args) == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "bundle").exists()


def _graph_with_external_weights(folder):
    """y = (x @ W + b) @ T(V): W read by shape, b by an Add, V through a Transpose; every tensor on disk."""
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    w, b, v = (rng.standard_normal(s).astype(np.float32) for s in ((8, 16), (16,), (4, 16)))
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["x", "W"], ["h"]), helper.make_node("Add", ["h", "b"], ["hb"]),
         helper.make_node("Transpose", ["V"], ["Vt"], perm=[1, 0]), helper.make_node("MatMul", ["hb", "Vt"], ["y"])],
        "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [2, 8])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [2, 4])],
        [numpy_helper.from_array(w, "W"), numpy_helper.from_array(b, "b"), numpy_helper.from_array(v, "V")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    folder.mkdir(exist_ok=True)
    src = folder / "decode.onnx"
    onnx.save(model, str(src), save_as_external_data=True, location="decode.onnx.data", size_threshold=0)
    return src, (w, b, v)


def test_fusions_load_only_the_values_they_read_from_the_models_own_folder(tmp_path, monkeypatch):
    from linkvla.export.quantize import load_values_fusions_read

    src, _ = _graph_with_external_weights(tmp_path)
    model = onnx.load(str(src), load_external_data=False)
    monkeypatch.chdir(tmp_path.parent)  # not the model's folder: nothing may resolve against the working directory
    assert sorted(load_values_fusions_read(model, tmp_path)) == ["V", "b"]
    on_disk = {t.name for t in model.graph.initializer if t.data_location == onnx.TensorProto.EXTERNAL}
    assert on_disk == {"W"}  # the MatMul weight, the one that is GBs at real size, stays in the data file


def test_the_optimized_graph_computes_what_its_source_does_wherever_it_is_run_from(tmp_path, monkeypatch):
    import onnxruntime as ort
    from linkvla.export.quantize import optimize

    src, (w, b, v) = _graph_with_external_weights(tmp_path / "graphs")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    dst = src.with_name("decode.fused.onnx")
    optimize(src, dst, "decode", heads=1, hidden=16)
    x = np.random.default_rng(1).standard_normal((2, 8)).astype(np.float32)
    (y,) = ort.InferenceSession(str(dst), providers=["CPUExecutionProvider"]).run(None, {"x": x})
    np.testing.assert_allclose(y, (x @ w + b) @ v.T, rtol=1e-5, atol=1e-5)  # the arithmetic, by hand
    fused = onnx.load(str(dst), load_external_data=False)
    assert {t.name for t in fused.graph.initializer if t.data_location == onnx.TensorProto.EXTERNAL} == {"W"}
