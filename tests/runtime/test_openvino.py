"""The optional OpenVINO backend for the vision graph: the same bundle, the same plans within the int8 bounds.

Skipped, with the reason, where the openvino package is not installed (the dev extra installs it)."""

import numpy as np
import onnx
import pytest
from linkvla.core.contract import VISION, VISION_W8
from linkvla.export.check import QUANT_BOUNDS, waypoint_deviation
from linkvla.export.cli import main as export_main
from linkvla.runtime import BundleError, Engine
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.phases import Phases
from linkvla.sim.render import road_frame

pytest.importorskip("openvino", reason="the openvino extra is not installed: pip install 'linkvla-edge[openvino]'")


def _external(bundle: Bundle, graph: str) -> dict[str, tuple[int, int]]:
    """name -> (data type, offset in weights.bin) of a graph's external initializers."""
    out = {}
    for t in onnx.load(str(bundle.graph_file(graph)), load_external_data=False).graph.initializer:
        if t.data_location == onnx.TensorProto.EXTERNAL:
            out[t.name] = (t.data_type, int({e.key: e.value for e in t.external_data}["offset"]))
    return out


@pytest.mark.parametrize("recipe", ["int8", "int4"])
def test_the_weight_only_vision_graph_reuses_the_int8_weights(bundles, recipe):
    b = Bundle.open(bundles[recipe])
    assert VISION_W8 in b.manifest["graphs"] and b.graph_io(VISION_W8) == b.graph_io(VISION)
    w8 = {v for v in _external(b, VISION_W8).values() if v[0] == onnx.TensorProto.INT8}
    assert w8 and w8 <= set(_external(b, VISION).values())  # every int8 weight is the vision graph's own, stored once


@pytest.mark.parametrize("recipe", ["float32", "int8", "int4"])
def test_vision_on_openvino_matches_onnxruntime_and_plans_within_the_int8_bounds(bundles, recipe):
    b = Bundle.open(bundles[recipe])
    ort_phases, ov_phases = Phases(b), Phases(b, vision="openvino")
    assert ov_phases.backends["vision"].startswith("openvino") and VISION not in ov_phases.sessions
    frame = road_frame(0.001)
    engine = Engine(b)
    pixels = np.random.default_rng(0).standard_normal((2, 3, 112, 112)).astype(np.float32)
    a, o = ort_phases.encode_image(pixels), ov_phases.encode_image(pixels)
    assert a.shape == o.shape and np.corrcoef(a.ravel(), o.ravel())[0, 1] > 0.999
    ov_engine = Engine(b, vision_backend="openvino")
    want = engine.plan(frame, speed=5.0, target=(25.0, 0.0))
    got = ov_engine.plan(frame, speed=5.0, target=(25.0, 0.0))
    assert got.to_dict()["backends"]["vision"].startswith("openvino")
    assert waypoint_deviation(b.codebook, got.tokens, want.tokens).mean() <= QUANT_BOUNDS["int8"]["c2f_mean_m"]


def test_a_quantized_bundle_without_the_weight_only_graph_is_refused_for_openvino(bundles, tmp_path):
    import json
    import shutil

    old = tmp_path / "old"
    shutil.copytree(bundles["int8"], old)
    manifest = json.loads((old / "bundle.json").read_text())
    del manifest["graphs"][VISION_W8]
    (old / "bundle.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="no vision_w8 graph for OpenVINO.*re-export"):
        Engine.load(old, verify=False, vision_backend="openvino")


def test_export_check_reports_the_openvino_backend(bundles, capsys):
    assert export_main(["--check", str(bundles["int8"])]) == 0
    out = capsys.readouterr().out
    assert "golden, vision on openvino" in out and "OK" in out
    manifest = Bundle.open(bundles["int8"]).manifest["quantization"]
    assert any(k.startswith("openvino") for k in manifest["golden_deviation_m_by_vision_backend"])
