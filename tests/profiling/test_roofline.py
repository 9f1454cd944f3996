"""The roofline's arithmetic against hand counts (2 M K N operations a GEMM; a copy reads and writes its array), and
the probe's int8 GEMM computing the same product as float32."""

from __future__ import annotations

import importlib.util

import numpy as np
import onnxruntime as ort
import pytest
from linkvla.profiling import roofline


def test_median_ms_is_the_median_after_the_warm_up(monkeypatch):
    # a clock that advances 1, 2, ... 9 ms a call: two warm-up calls are not timed, then 3, 5 and 4 ms
    ticks = iter([0, 3, 3, 8, 8, 12])
    monkeypatch.setattr(roofline.time, "perf_counter", lambda: next(ticks) / 1e3)
    calls = []
    assert roofline.median_ms(lambda: calls.append(1), runs=3, warmup=2) == 4.0
    assert len(calls) == 5


def test_rates_are_the_hand_counted_work_over_the_measured_time():
    every_probe_takes_1_ms = lambda fn, runs: 1.0  # noqa: E731
    # 2 x 1000 x 1000 x 500 = 1e9 operations in 1 ms: 1 TOP/s; 16 MB copied: 2 x 16 x 2^20 bytes in 1 ms
    r = roofline.measure(1, gemm=(1000, 1000, 500), copy_mb=16, runs=3, timer=every_probe_takes_1_ms,
                         openvino=importlib.util.find_spec("openvino") is not None)
    assert r.float32_tops == 1.0 and r.int8_tops == 1.0
    assert r.openvino_int8_tops in (None, 1.0) and r.openvino_float_tops == r.openvino_int8_tops
    assert r.memory_gb_s == pytest.approx(2 * 16 * 2**20 / 1e-3 / 1e9)  # 33.6 GB/s


def test_the_int8_gemm_is_onnxruntimes_dynamic_quantization_and_agrees_with_float32(monkeypatch):
    seen = {}

    class Recording(ort.InferenceSession):
        def run(self, names, feeds, *a):
            out = super().run(names, feeds, *a)
            seen.setdefault(self._model_path, (feeds["x"], out[0]))
            return out

    monkeypatch.setattr(roofline.ort, "InferenceSession", Recording)
    roofline.gemm_tops(1, 8, 64, 32, runs=1)
    (x, y32), (_, y8) = [seen[k] for k in sorted(seen)]  # f32.onnx, q8.onnx
    w = np.random.default_rng(0).standard_normal((64, 32)).astype(np.float32)  # the probe's weights, drawn first
    np.testing.assert_allclose(y32, x @ w, rtol=1e-4, atol=1e-4)
    assert np.corrcoef(y8.ravel(), (x @ w).ravel())[0, 1] > 0.999


def test_without_onnx_the_error_says_what_to_install_or_pass(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "onnx", None)
    with pytest.raises(roofline.RooflineError, match=r"needs the 'onnx' package .* --roofline REPORT"):
        roofline.gemm_tops(1, 8, 8, 8, runs=1)


def test_openvinos_int8_gemm_is_the_vision_graphs_qdq_form_as_an_int8_kernel_and_agrees_with_float32(monkeypatch):
    pytest.importorskip("openvino", reason="the openvino extra is not installed: pip install 'linkvla-edge[openvino]'")
    from linkvla.runtime import openvino_vision

    compiled = []

    def recording(model, threads):
        out = real(model, threads)
        compiled.append(out[0])
        return out

    real = openvino_vision.compile_cpu
    monkeypatch.setattr(openvino_vision, "compile_cpu", recording)
    roofline.openvino_gemm_tops(1, 8, 64, 32, runs=1)
    x, w = roofline.probe_operands(8, 64, 32)
    for c, kernel in zip(compiled, ("f32", "i8"), strict=True):  # float, then int8
        kinds = openvino_vision.kernel_counts(c)
        assert ("FullyConnected", kernel) in kinds or kernel == "f32" and ("FullyConnected", "bf16") in kinds, kinds
        y = c.create_infer_request().infer({"x": x})[0]
        assert np.corrcoef(y.ravel(), (x @ w).ravel())[0, 1] > 0.999


def test_without_openvino_its_rates_say_what_to_install(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "openvino", None)
    with pytest.raises(roofline.RooflineError, match=r"OpenVINO's GEMM rates need the openvino package"):
        roofline.openvino_gemm_tops(1, 8, 8, 8, runs=1)
