"""The optional OpenVINO backend for the vision graph: the same bundle, the same plans within the int8 bounds.

Skipped, with the reason, where the openvino package is not installed (the dev extra installs it)."""

import numpy as np
import pytest
from linkvla.apps.export import main as export_main
from linkvla.core.contract import VISION
from linkvla.export.check import QUANT_BOUNDS, waypoint_deviation
from linkvla.runtime import Engine
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.openvino_vision import OpenVinoVision
from linkvla.runtime.phases import Phases
from linkvla.sim.render import road_frame

pytest.importorskip("openvino", reason="the openvino extra is not installed: pip install 'linkvla-edge[openvino]'")


@pytest.mark.parametrize("recipe", ["int8", "int4"])
def test_openvino_runs_the_calibrated_vision_graph_as_int8_linear_layers_and_float_attention(bundles, recipe):
    b = Bundle.open(bundles[recipe])
    kernels = OpenVinoVision(b, threads=1).kernels()
    layers = b.manifest["model"]["vision"]["layers"]
    # four linear layers a block (qkv, proj, fc1, fc2) plus the projector's two, all int8 GEMMs
    assert kernels.get(("FullyConnected", "i8"), 0) == 4 * layers + 2, kernels
    assert not any(kind == "FullyConnected" and precision not in ("i8", "u8") for kind, precision in kernels)
    assert not any(precision in ("i8", "u8") for kind, precision in kernels if kind == "Subgraph")  # attention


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


def test_export_check_reports_the_openvino_backend(bundles, capsys):
    assert export_main(["--check", str(bundles["int8"])]) == 0
    out = capsys.readouterr().out
    assert "golden, vision on openvino" in out and "OK" in out
    manifest = Bundle.open(bundles["int8"]).manifest["quantization"]
    assert any(k.startswith("openvino") for k in manifest["golden_deviation_m_by_vision_backend"])


def test_a_profile_with_vision_on_openvino_floors_it_at_openvinos_rates(bundles, tmp_path):
    import json
    from pathlib import Path

    from linkvla.apps.profile import main
    from linkvla.profiling.report import cpu

    roof = tmp_path / "roofline.json"
    roof.write_text(json.dumps({"bench": "roofline", "cpu": cpu(), "results": {
        "gemm_float32_tops": 0.5, "gemm_int8_tops": 2.0, "memory_gb_s": 20.0,
        "gemm_openvino_float_tops": 0.05, "gemm_openvino_int8_tops": 0.1}}))
    out = tmp_path / "r.json"
    tiny = Path(__file__).resolve().parents[2] / "profiles" / "tiny-2core.toml"
    assert main([str(tiny), "--bundle", str(bundles["int8"]), "--frames", "2", "--warmup", "1",
                 "--vision-backend", "openvino", "--roofline", str(roof), "--report", str(out)]) in (0, 1)
    r = json.loads(out.read_text())
    # the tiny frame's vision, 27,983,872 int8 FLOPs at 0.1 TOP/s and 4,326,400 attention FLOPs at 0.05
    # (tests/profiling/test_floors.py): 0.366 ms, where onnxruntime's rates would give 0.023 ms
    assert r["backends"]["vision"].startswith("openvino") and r["floors_ms"]["encode_image"] == 0.366


def resident_kb_of_mappings_under(folder) -> dict[str, int]:
    """perms -> resident kB of this process's mappings of files under `folder`, as the kernel counts them."""
    from pathlib import Path

    inside, out, current = str(Path(folder).resolve()), {}, None
    for line in open("/proc/self/smaps"):
        fields = line.split()
        if not fields[0].endswith(":"):  # a mapping's header: "lo-hi perms offset dev inode [path]"
            current = fields[1] if len(fields) >= 6 and fields[5].startswith(inside) else None
        elif fields[0] == "Rss:" and current is not None:
            out[current] = out.get(current, 0) + int(fields[1])
    return out


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="reads /proc/self/smaps")
def test_the_backend_keeps_no_second_copy_of_the_vision_weights_mapped(bundles):
    b = Bundle.open(bundles["int8"])
    vision = OpenVinoVision(b, threads=1)
    # OpenVINO maps the weight file read-only; after its repacking at load none of those pages stay resident
    # (the kernel's own count), and the tiles still encode as onnxruntime's do
    mapped = resident_kb_of_mappings_under(b.path)
    assert vision.dropped_bytes > 0 and all(kb == 0 for perms, kb in mapped.items() if perms.startswith("r-")), mapped
    pixels = np.random.default_rng(1).standard_normal((2, 3, 112, 112)).astype(np.float32)
    want, got = Phases(b).encode_image(pixels), vision(pixels)
    assert np.corrcoef(want.ravel(), got.ravel())[0, 1] > 0.999
    assert np.array_equal(vision(pixels[1:]), got[len(got) // 2 :])  # a tile encodes alone as it does in a frame
