"""The vision graph on OpenVINO's CPU plugin: the optional second backend (`pip install 'linkvla-edge[openvino]'`).

On CPUs with AMX-BF16 (Xeon 4th generation on) OpenVINO runs the vision encoder in bf16 with the weights
kept int8 (weight-only compression), about twice as fast as onnxruntime's dynamic int8 on the same cores
(docs/performance.md). It reads the bundle's own ONNX files: `vision_w8` in a quantized bundle (the same
int8 weights as `vision`, dequantized in the graph), `vision` in a float32 bundle. The decoder graphs stay
on onnxruntime, whose IOBinding keeps the KV cache in place between calls; the plan and the bundle
contract do not change with the backend.
"""

from __future__ import annotations

import numpy as np
from linkvla.core.contract import PIXEL_VALUES, VISION, VISION_W8

from .bundle import Bundle, BundleError

BACKENDS = ("onnxruntime", "openvino")


class OpenVinoVision:
    """encode_image on OpenVINO: tiles (N, 3, S, S) float32 -> image embeddings (N * tokens_per_tile, A)."""

    def __init__(self, bundle: Bundle, threads: int):
        try:
            import openvino as ov
        except ImportError as e:
            raise BundleError(f"the openvino backend needs the openvino package ({e}); "
                              "pip install 'linkvla-edge[openvino]', or use the default onnxruntime backend") from None
        graph = self.graph_for(bundle)
        core = ov.Core()
        # bf16 only where the CPU computes it natively (AMX or AVX512-BF16); elsewhere OpenVINO's f32
        self.precision = "bf16" if "BF16" in core.get_property("CPU", "OPTIMIZATION_CAPABILITIES") else "f32"
        config = {"INFERENCE_PRECISION_HINT": self.precision, "INFERENCE_NUM_THREADS": threads,
                  "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1}
        self.graph = graph
        self.compiled = core.compile_model(core.read_model(str(bundle.graph_file(graph))), "CPU", config)
        self.request = self.compiled.create_infer_request()

    @staticmethod
    def graph_for(bundle: Bundle) -> str:
        """Which of the bundle's vision graphs OpenVINO reads."""
        if VISION_W8 in bundle.manifest["graphs"]:
            return VISION_W8
        if bundle.manifest["quantization"]["recipe"] == "float32":
            return VISION
        raise BundleError(f"{bundle.path} has no {VISION_W8} graph for OpenVINO (its {VISION} graph is dynamic int8, "
                          "which OpenVINO runs slower than onnxruntime); re-export it with this toolkit's linkvla-export")

    def __call__(self, pixels: np.ndarray) -> np.ndarray:
        self.request.infer({PIXEL_VALUES: np.ascontiguousarray(pixels, np.float32)})
        return self.request.get_output_tensor(0).data.copy()
