"""What this CPU allows: onnxruntime's float32 and dynamic-int8 GEMM rates and the memory bandwidth.

A phase's floor is its work at these rates (FLOPs at the GEMM rate, bytes at the bandwidth), so a timing reads as
a multiple of what the hardware can do at all, which carries across CPUs where milliseconds do not. The GEMM is
one MatMul of M x K by K x N (default 512 x 2048 x 2048, the shape class of the decoder's prompt GEMMs); int8 is
onnxruntime's dynamic quantization of it (MatMulInteger with activations quantized per call), as the bundles'
decoder runs. The bandwidth is a 256 MB numpy copy, read plus write.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
from linkvla.runtime.report import Table

from .common import median_ms, progress

NAME = "roofline"
HELP = "GEMM rates (float32, int8) and memory bandwidth of this CPU"
RUNS = 20


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gemm", type=int, nargs=3, default=(512, 2048, 2048), metavar=("M", "K", "N"),
                   help="the GEMM's shape (default 512 2048 2048)")
    p.add_argument("--copy-mb", type=int, default=256, help="the bandwidth probe's array (default 256 MB)")


def gemm_tops(threads: int, m: int, k: int, n: int, runs: int) -> dict[str, float]:
    """{float32, int8}: tera-operations a second (2 M K N per product) of onnxruntime's CPU provider."""
    import onnx
    import onnxruntime as ort
    from linkvla.runtime.phases import session_options
    from onnx import TensorProto, helper
    from onnxruntime.quantization import QuantType, quantize_dynamic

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
        for name, path in progress((("float32", f32), ("int8", q8)), "roofline: GEMMs"):
            s = ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])
            ms = median_ms(lambda s=s: s.run(None, {"x": x}), runs=runs)
            out[name] = 2 * m * k * n / (ms / 1e3) / 1e12
    return out


def memory_gb_s(megabytes: int, runs: int) -> float:
    a = np.ones(megabytes * 2**20 // 4, np.float32)
    b = np.empty_like(a)
    ms = median_ms(lambda: np.copyto(b, a), runs=max(3, runs // 2))
    return 2 * a.nbytes / (ms / 1e3) / 1e9  # read + write


def run(args: argparse.Namespace) -> dict:
    tops = gemm_tops(args.threads, *args.gemm, args.runs)
    return {"gemm_float32_tops": round(tops["float32"], 3), "gemm_int8_tops": round(tops["int8"], 3),
            "int8_over_float32": round(tops["int8"] / tops["float32"], 2),
            "memory_gb_s": round(memory_gb_s(args.copy_mb, args.runs), 1)}


def table(results: dict) -> Table:
    return Table(("measure", "this CPU"), (
        ("float32 GEMM, TFLOP/s (onnxruntime)", results["gemm_float32_tops"]),
        ("int8 GEMM, TOP/s (onnxruntime, dynamic)", results["gemm_int8_tops"]),
        ("int8 / float32", results["int8_over_float32"]),
        ("memory, GB/s (copy, read + write)", results["memory_gb_s"]),
    ))
