"""The roofline's arithmetic against hand counts: 2 M K N operations a GEMM, a copy reads and writes its array."""

from __future__ import annotations

import argparse

import pytest
from linkvla.bench import roofline


def test_rates_are_the_hand_counted_work_over_the_measured_time(monkeypatch):
    monkeypatch.setattr(roofline, "median_ms", lambda fn, runs: 1.0)  # every probe takes 1 ms
    # 2 x 1000 x 1000 x 500 = 1e9 operations in 1 ms: 1 TOP/s; 16 MB copied: 2 x 16 x 2^20 bytes in 1 ms
    args = argparse.Namespace(threads=1, gemm=(1000, 1000, 500), copy_mb=16, runs=3)
    r = roofline.run(args)
    assert r["gemm_float32_tops"] == 1.0 and r["gemm_int8_tops"] == 1.0 and r["int8_over_float32"] == 1.0
    assert r["memory_gb_s"] == pytest.approx(2 * 16 * 2**20 / 1e-3 / 1e9, abs=0.05)  # 33.6 GB/s


def test_the_int8_gemm_is_onnxruntimes_dynamic_quantization_and_agrees_with_float32():
    # the probe times real products: the quantized graph must compute the same GEMM within int8's error
    import numpy as np
    import onnxruntime as ort

    seen = {}

    class Recording(ort.InferenceSession):
        def run(self, names, feeds, *a):
            out = super().run(names, feeds, *a)
            seen.setdefault(self._model_path, (feeds["x"], out[0]))
            return out

    orig = ort.InferenceSession
    ort.InferenceSession = Recording
    try:
        roofline.gemm_tops(1, 8, 64, 32, runs=1)
    finally:
        ort.InferenceSession = orig
    (x, y32), (_, y8) = [seen[k] for k in sorted(seen)]  # f32.onnx, q8.onnx
    rng = np.random.default_rng(0)
    w = rng.standard_normal((64, 32)).astype(np.float32)
    np.testing.assert_allclose(y32, x @ w, rtol=1e-4, atol=1e-4)
    assert np.corrcoef(y8.ravel(), (x @ w).ravel())[0, 1] > 0.999
