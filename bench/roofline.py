"""What this CPU allows: onnxruntime's float32 and dynamic-int8 GEMM rates, OpenVINO's float and static-int8 rates
where openvino is installed, and the memory bandwidth.

A phase's floor is its work at these rates (FLOPs at the GEMM rate, bytes at the bandwidth: profiling/floors.py),
so a timing reads as a multiple of what the hardware can do at all, which carries across CPUs where milliseconds
do not. linkvla-profile measures the same roofline before it times a profile (profiling/roofline.py); this report is
what a vehicle without the onnx package gives it instead (`linkvla-profile --roofline REPORT`). The GEMM is one
MatMul of M x K by K x N (default 512 x 2048 x 2048, the shape class of the decoder's prompt GEMMs); int8 is
onnxruntime's dynamic quantization of it, as the bundles' decoder runs, and OpenVINO's the static QDQ form of the
vision graph, which is what that backend runs (profiling/roofline.py). The bandwidth is a numpy copy.
"""

from __future__ import annotations

import argparse
import importlib.util

from linkvla.profiling import roofline as rl
from linkvla.profiling.report import Table

NAME = "roofline"
HELP = "GEMM rates (float32, int8) and memory bandwidth of this CPU"
RUNS = 20


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gemm", type=int, nargs=3, default=rl.GEMM, metavar=("M", "K", "N"),
                   help="the GEMM's shape (default 512 2048 2048)")
    p.add_argument("--copy-mb", type=int, default=256, help="the bandwidth probe's array (default 256 MB)")


def run(args: argparse.Namespace) -> dict:
    openvino = importlib.util.find_spec("openvino") is not None
    roof = rl.measure(args.threads, tuple(args.gemm), args.copy_mb, args.runs, openvino=openvino)
    out = {"gemm_float32_tops": round(roof.float32_tops, 3), "gemm_int8_tops": round(roof.int8_tops, 3),
           "int8_over_float32": round(roof.int8_tops / roof.float32_tops, 2), "memory_gb_s": round(roof.memory_gb_s, 1)}
    if openvino:
        out |= {"gemm_openvino_float_tops": round(roof.openvino_float_tops, 3),
                "gemm_openvino_int8_tops": round(roof.openvino_int8_tops, 3)}
    else:
        out["openvino"] = "not installed (pip install 'linkvla-edge[openvino]'): onnxruntime's rates only"
    return out


def table(results: dict) -> Table:
    return Table(("measure", "this CPU"), (
        ("float32 GEMM, TFLOP/s (onnxruntime)", results["gemm_float32_tops"]),
        ("int8 GEMM, TOP/s (onnxruntime, dynamic)", results["gemm_int8_tops"]),
        ("int8 / float32", results["int8_over_float32"]),
        *((("float GEMM, TFLOP/s (OpenVINO, the vision backend's precision)", results["gemm_openvino_float_tops"]),
           ("int8 GEMM, TOP/s (OpenVINO, static QDQ)", results["gemm_openvino_int8_tops"]))
          if "gemm_openvino_int8_tops" in results else ()),
        ("memory, GB/s (copy, read + write)", results["memory_gb_s"]),
    ))
