"""What this CPU allows, measured in this process on its threads: onnxruntime's float32 and dynamic-int8 GEMM
rates, OpenVINO's float and static-int8 rates where asked, and the memory bandwidth (profiling/floors.py turns them
into each phase's floor).

The GEMM is one MatMul of M x K by K x N (default 512 x 2048 x 2048, the shape class of the decoder's prompt
GEMMs). onnxruntime's int8 is its dynamic quantization of it (MatMulInteger with activations quantized per call),
as the bundles' decoder runs. OpenVINO's int8 is the form of the bundles' vision graph, which is what that backend
runs: QuantizeLinear/DequantizeLinear pairs, per-tensor int8 activations and per-channel symmetric int8 weights,
which OpenVINO fuses into an int8 FullyConnected; both of its graphs compile as the backend compiles
(runtime/openvino_vision.compile_cpu). The bandwidth is a numpy copy, read plus write. Building the graphs needs
the onnx package (the export extra); the vehicle's runtime-only install reads a roofline report instead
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
from linkvla.runtime.phases import session_options

from .floors import Roofline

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


def _onnx():
    try:
        import onnx
    except ModuleNotFoundError as e:
        raise RooflineError(f"measuring the roofline builds ONNX graphs and needs the {e.name!r} package "
                            "(pip install 'linkvla-edge[export]'); without it, pass --roofline REPORT, a report "
                            "that `linkvla-bench roofline` wrote on this CPU") from None
    return onnx


def probe_operands(m: int, k: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The probe's activations x (M, K) and weights w (K, N), the same every run (weights drawn first)."""
    rng = np.random.default_rng(0)
    w = rng.standard_normal((k, n)).astype(np.float32)
    return rng.standard_normal((m, k)).astype(np.float32), w


def write_gemm(path: Path, x: np.ndarray, w: np.ndarray, qdq: bool = False) -> None:
    """y = x @ w as an ONNX model at `path`; qdq: as the bundles' static-int8 vision graph writes a linear layer
    (x through a per-tensor int8 QuantizeLinear/DequantizeLinear pair, w stored as int8 with per-column scales)."""
    onnx = _onnx()
    from onnx import TensorProto, helper, numpy_helper

    (m, k), n = x.shape, w.shape[1]
    if qdq:
        sx = np.float32(np.abs(x).max() / 127)
        sw = (np.abs(w).max(axis=0) / 127).astype(np.float32)
        inits = [numpy_helper.from_array(np.round(w / sw).astype(np.int8), "wq"), numpy_helper.from_array(sw, "sw"),
                 numpy_helper.from_array(np.zeros(n, np.int8), "zw"), numpy_helper.from_array(np.array(sx), "sx"),
                 numpy_helper.from_array(np.array(0, np.int8), "zx")]
        nodes = [helper.make_node("QuantizeLinear", ["x", "sx", "zx"], ["xq"]),
                 helper.make_node("DequantizeLinear", ["xq", "sx", "zx"], ["xd"]),
                 helper.make_node("DequantizeLinear", ["wq", "sw", "zw"], ["wd"], axis=1),
                 helper.make_node("MatMul", ["xd", "wd"], ["y"])]
    else:
        inits, nodes = [numpy_helper.from_array(w, "w")], [helper.make_node("MatMul", ["x", "w"], ["y"])]
    graph = helper.make_graph(nodes, "gemm", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [m, k])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [m, n])], inits)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), str(path))


def gemm_tops(threads: int, m: int, k: int, n: int, runs: int,
              timer: Callable[[Callable[[], object], int], float] = median_ms) -> dict[str, float]:
    """{float32, int8}: tera-operations a second (2 M K N per product) of onnxruntime's CPU provider."""
    x, w = probe_operands(m, k, n)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        f32 = Path(tmp) / "f32.onnx"
        write_gemm(f32, x, w)  # first: without onnx it says what to install, and the quantizer needs onnx too
        from onnxruntime.quantization import QuantType, quantize_dynamic

        q8 = Path(tmp) / "q8.onnx"
        quantize_dynamic(str(f32), str(q8), weight_type=QuantType.QInt8)
        for name, path in (("float32", f32), ("int8", q8)):
            s = ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])
            ms = timer(lambda s=s: s.run(None, {"x": x}), runs)
            out[name] = 2 * m * k * n / (ms / 1e3) / 1e12
    return out


def openvino_gemm_tops(threads: int, m: int, k: int, n: int, runs: int,
                       timer: Callable[[Callable[[], object], int], float] = median_ms) -> dict[str, float]:
    """{float, int8}: tera-operations a second of OpenVINO's CPU plugin, compiled as the vision backend compiles
    (float at its precision; int8 the vision graph's QDQ form, module docstring)."""
    try:
        import openvino  # noqa: F401
    except ModuleNotFoundError:
        raise RooflineError("OpenVINO's GEMM rates need the openvino package (pip install 'linkvla-edge[openvino]')") from None
    from linkvla.runtime.openvino_vision import compile_cpu

    x, w = probe_operands(m, k, n)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, qdq in (("float", False), ("int8", True)):
            path = Path(tmp) / f"{name}.onnx"
            write_gemm(path, x, w, qdq)
            request = compile_cpu(str(path), threads)[0].create_infer_request()
            ms = timer(lambda r=request: r.infer({"x": x}), runs)
            out[name] = 2 * m * k * n / (ms / 1e3) / 1e12
    return out


def memory_gb_s(megabytes: int, runs: int, timer: Callable[[Callable[[], object], int], float] = median_ms) -> float:
    a = np.ones(megabytes * 2**20 // 4, np.float32)
    b = np.empty_like(a)
    ms = timer(lambda: np.copyto(b, a), max(3, runs // 2))
    return 2 * a.nbytes / (ms / 1e3) / 1e9  # read + write


def measure(threads: int, gemm: tuple[int, int, int] = GEMM, copy_mb: int = 256, runs: int = 20,
            timer: Callable[[Callable[[], object], int], float] = median_ms, openvino: bool = False) -> Roofline:
    """The roofline of this process's cores, on `threads` intra-op threads; openvino: OpenVINO's rates too."""
    tops = gemm_tops(threads, *gemm, runs, timer)
    ov = openvino_gemm_tops(threads, *gemm, runs, timer) if openvino else {}
    return Roofline(float32_tops=tops["float32"], int8_tops=tops["int8"], memory_gb_s=memory_gb_s(copy_mb, runs, timer),
                    openvino_float_tops=ov.get("float"), openvino_int8_tops=ov.get("int8"))
