"""What this CPU allows, measured in this process on its threads: onnxruntime's float32 and dynamic-int8 GEMM
rates and the memory bandwidth (runtime/floors.py turns them into each phase's floor).

The GEMM is one MatMul of M x K by K x N (default 512 x 2048 x 2048, the shape class of the decoder's prompt
GEMMs); int8 is onnxruntime's dynamic quantization of it (MatMulInteger with activations quantized per call), as
the bundles' decoder runs. The bandwidth is a numpy copy, read plus write. Building the two graphs needs the onnx
package (the export extra); the vehicle's runtime-only install reads a roofline report instead
(`linkvla-profile --roofline`, written by `linkvla-bench roofline`).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnxruntime as ort

from .floors import Roofline
from .phases import session_options

GEMM = (512, 2048, 2048)


class RooflineError(RuntimeError):
    """The roofline cannot be measured here; the message says what to install or pass instead."""


def median_ms(fn: Callable[[], object], runs: int, warmup: int = 2) -> float:
    """The median wall time of fn() over `runs` calls after `warmup` calls, in milliseconds (every benchmark's
    timing: linkvla-bench imports it from here)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def gemm_tops(threads: int, m: int, k: int, n: int, runs: int,
              timer: Callable[[Callable[[], object], int], float] = median_ms) -> dict[str, float]:
    """{float32, int8}: tera-operations a second (2 M K N per product) of onnxruntime's CPU provider."""
    try:
        import onnx
        from onnx import TensorProto, helper
        from onnxruntime.quantization import QuantType, quantize_dynamic
    except ModuleNotFoundError as e:
        raise RooflineError(f"measuring the roofline builds two ONNX graphs and needs the {e.name!r} package "
                            "(pip install 'linkvla-edge[export]'); without it, pass --roofline REPORT, a report "
                            "that `linkvla-bench roofline` wrote on this CPU") from None
    rng = np.random.default_rng(0)
    w = helper.make_tensor("w", TensorProto.FLOAT, [k, n], rng.standard_normal((k, n)).astype(np.float32).ravel())
    graph = helper.make_graph([helper.make_node("MatMul", ["x", "w"], ["y"])], "gemm",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [m, k])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [m, n])], [w])
    x = rng.standard_normal((m, k)).astype(np.float32)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        f32 = Path(tmp) / "f32.onnx"
        onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), str(f32))
        q8 = Path(tmp) / "q8.onnx"
        quantize_dynamic(str(f32), str(q8), weight_type=QuantType.QInt8)
        for name, path in (("float32", f32), ("int8", q8)):
            s = ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])
            ms = timer(lambda s=s: s.run(None, {"x": x}), runs)
            out[name] = 2 * m * k * n / (ms / 1e3) / 1e12
    return out


def memory_gb_s(megabytes: int, runs: int, timer: Callable[[Callable[[], object], int], float] = median_ms) -> float:
    a = np.ones(megabytes * 2**20 // 4, np.float32)
    b = np.empty_like(a)
    ms = timer(lambda: np.copyto(b, a), max(3, runs // 2))
    return 2 * a.nbytes / (ms / 1e3) / 1e9  # read + write


def measure(threads: int, gemm: tuple[int, int, int] = GEMM, copy_mb: int = 256, runs: int = 20,
            timer: Callable[[Callable[[], object], int], float] = median_ms) -> Roofline:
    """The roofline of this process's cores, on `threads` intra-op threads."""
    tops = gemm_tops(threads, *gemm, runs, timer)
    return Roofline(float32_tops=tops["float32"], int8_tops=tops["int8"], memory_gb_s=memory_gb_s(copy_mb, runs, timer))
