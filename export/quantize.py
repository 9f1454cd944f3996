"""Graph optimisation and quantization recipes: float32, int8, int4. Each writes a file and reports what it did.

    float32  onnxruntime transformer-optimizer fusions only
    int8     decoder graphs: fusions, then dynamic int8 (onnxruntime.quantization.quantize_dynamic) of every
             MatMul and the embedding Gather: int8 weights, activations quantised per call;
             vision: static int8 of the linear layers and the patch Conv, calibrated on frames of the
             synthetic world (nncf), attention float: the one form that both engines run fast
    int4     fusions; decoder graphs: weight-only 4-bit MatMulNBits (INT4_BLOCK weights a scale, symmetric,
             accuracy level 4: int8 activations in the kernel) for every MatMul but the two heads, which get
             dynamic int8, since a 4-bit lm_head damages token choice (docs/facts.md, "Deployment"); vision as int8

Where the fusions come from: optimize_model(opt_level=0), the Python fusions only, so the graph stays
portable; onnxruntime's own graph optimizer runs again when a session opens.
"""

from __future__ import annotations

import contextlib
import io
import logging
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
from linkvla.core.bundle_format import INT4_BLOCK, RECIPES
from linkvla.core.contract import PIXEL_VALUES, VISION

OPTIMIZER_MODEL_TYPE = {"vision": "vit", "prefill": "gpt2", "refine": "gpt2", "decode": "gpt2", "decoder": "gpt2",
                        "language": "gpt2", "driving": "gpt2"}


@dataclass(frozen=True)
class GraphReport:
    fusions: dict[str, int]  # fused operator -> count, from the transformer optimizer
    quantized_ops: dict[str, int]  # quantized operator types in the result -> count

    def to_dict(self) -> dict:
        return {"fusions": self.fusions, "quantized_ops": self.quantized_ops}


@contextlib.contextmanager
def _quiet():
    """onnxruntime's optimizer and quantizer log per node; the CLI prints its own summary instead."""
    previous = logging.root.manager.disable
    logging.disable(logging.WARNING)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        logging.disable(previous)


def optimize(src: Path, dst: Path, graph: str, heads: int, hidden: int) -> dict[str, int]:
    """Fuse on the graph's structure: the large weights stay in src's data file, which dst (written beside it)
    keeps referencing. Loading them all would cost GBs at real size; the few tensors a fusion reads by value
    are loaded first, from src's own folder (onnx >= 1.24 no longer resolves external data against the
    working directory, and a working directory is no place to look for it)."""
    from onnxruntime.transformers.optimizer import optimize_model

    if dst.parent != src.parent:
        raise ValueError("optimize: dst must sit beside src so that its external-data references stay valid")
    structure = onnx.load(str(src), load_external_data=False)
    load_values_fusions_read(structure, src.parent)
    with _quiet():
        opt = optimize_model(structure, model_type=OPTIMIZER_MODEL_TYPE[graph], num_heads=heads, hidden_size=hidden,
                             opt_level=0)
        fused = {k: int(v) for k, v in opt.get_fused_operator_statistics().items() if v}
    # intermediate shapes recorded before fusion can contradict the fused graph; the quantizer re-infers them
    del opt.model.graph.value_info[:]
    with _quiet():  # it logs at INFO, which the int4 quantizer's import turns on for the root logger
        opt.save_model_to_file(str(dst))  # its saver also declares the com.microsoft opset of the fused ops
    return fused


# Operators whose constant operand the fusions match by shape alone: the large weights, left on disk.
READ_BY_SHAPE = frozenset({"MatMul", "Gemm", "Conv", "Gather"})


def load_values_fusions_read(model: onnx.ModelProto, base_dir: Path) -> list[str]:
    """Load into `model` the external initializers that some node other than a READ_BY_SHAPE one consumes:
    norm weights, biases, a weight behind a Transpose (which the constant folding rewrites). Returns their
    names. Every other external initializer keeps its reference into base_dir's data file."""
    from onnx.external_data_helper import load_external_data_for_tensor, uses_external_data

    consumers: dict[str, set[str]] = {}
    for node in model.graph.node:
        for name in node.input:
            consumers.setdefault(name, set()).add(node.op_type)
    loaded = []
    for tensor in model.graph.initializer:
        if uses_external_data(tensor) and not consumers.get(tensor.name, set()) <= READ_BY_SHAPE:
            load_external_data_for_tensor(tensor, str(base_dir))
            tensor.data_location = onnx.TensorProto.DEFAULT
            del tensor.external_data[:]
            loaded.append(tensor.name)
    return loaded


def _head_matmuls(model: onnx.ModelProto, widths: set[int]) -> list[str]:
    """MatMul nodes whose constant right operand has `widths` columns: the text and action heads."""
    shapes = {t.name: tuple(t.dims) for t in model.graph.initializer}
    return [n.name for n in model.graph.node
            if n.op_type == "MatMul" and len(shapes.get(n.input[1], ())) == 2 and shapes[n.input[1]][1] in widths]


def _count_ops(path: Path, kinds: tuple[str, ...]) -> dict[str, int]:
    proto = onnx.load(str(path), load_external_data=False)
    return dict(sorted(Counter(n.op_type for n in proto.graph.node if n.op_type in kinds).items()))


QUANT_OPS = ("MatMulInteger", "ConvInteger", "DynamicQuantizeLinear", "QuantizeLinear", "DequantizeLinear", "MatMulNBits",
             "DynamicQuantizeMatMul", "QGather")


def int8(src: Path, dst: Path, nodes: list[str] | None = None) -> None:
    from onnxruntime.quantization import QuantType, quantize_dynamic

    with _quiet():
        quantize_dynamic(str(src), str(dst), weight_type=QuantType.QInt8, op_types_to_quantize=["MatMul", "Conv", "Gather"],
                         nodes_to_quantize=nodes, use_external_data_format=True,
                         # DefaultTensorType: onnx's shape inference cannot type the outputs of the fused
                         # com.microsoft norms; every such tensor here is float32
                         extra_options={"MatMulConstBOnly": True, "DefaultTensorType": onnx.TensorProto.FLOAT})


def int4_decoder(src: Path, dst: Path, head_widths: set[int]) -> None:
    from onnxruntime.quantization.matmul_nbits_quantizer import MatMulNBitsQuantizer

    model = onnx.load(str(src))
    heads = _head_matmuls(model, head_widths)
    assert heads, "int4: found no head MatMul to keep at 8 bit; the graph layout changed"
    gathers = [n.name for n in model.graph.node if n.op_type == "Gather" and n.input[0] in {t.name for t in model.graph.initializer}]
    mid = dst.with_name(dst.stem + ".nbits.onnx")
    with _quiet():
        q = MatMulNBitsQuantizer(model, bits=4, block_size=INT4_BLOCK, is_symmetric=True, accuracy_level=4,
                                 nodes_to_exclude=heads, op_types_to_quantize=("MatMul",))
        q.process()
        q.model.save_model_to_file(str(mid), use_external_data_format=True)
    int8(mid, dst, nodes=heads + gathers)  # the heads and the embedding at 8 bit


def attention_matmuls(model: onnx.ModelProto) -> list[str]:
    """MatMul nodes with no constant operand: QK^T and softmax . V of each attention layer."""
    constant = {t.name for t in model.graph.initializer} | {o for n in model.graph.node if n.op_type == "Constant" for o in n.output}
    return [n.name for n in model.graph.node if n.op_type == "MatMul" and not any(i in constant for i in n.input)]


def calibrated_int8_vision(src: Path, dst: Path, tiles: list[np.ndarray]) -> Path:
    """Static int8 of the vision graph's linear layers, activation ranges calibrated on `tiles` (camera
    frames preprocessed as the runtime does: the synthetic world's unless the user gives theirs); attention
    stays float.

    nncf (OpenVINO's compression library, ONNX backend) writes the result as QuantizeLinear/DequantizeLinear
    pairs: per-channel symmetric int8 weights, per-tensor activations, with SmoothQuant and bias correction
    (its transformer preset). Both engines read that one file: OpenVINO fuses the pairs into int8 AMX GEMMs
    and runs the rest in bf16, faster than its bf16 on the float graph on CPUs with AMX, where quantizing the
    attention MatMuls as well made it slower than that (docs/notebook/2026-12-17-performance-log.md); onnxruntime runs it as fast as
    a dynamic int8 graph. src is the unfused export: nncf knows the standard ops, and either
    engine fuses at load.
    """
    import nncf

    if not tiles:
        raise ValueError("calibrated_int8_vision: no calibration tiles")
    model = onnx.load(str(src))  # with its weights: the vision tower, 1.2 GB at real size
    attention = attention_matmuls(model)
    assert attention, "vision: found no attention MatMul to keep float; the graph layout changed"
    with _quiet():
        quantized = nncf.quantize(model, nncf.Dataset([{PIXEL_VALUES: t[None]} for t in tiles]),
                                  model_type=nncf.ModelType.TRANSFORMER, subset_size=len(tiles),
                                  ignored_scope=nncf.IgnoredScope(names=attention))
    onnx.save(quantized, str(dst), save_as_external_data=True, location=dst.name + ".data")
    return dst


def apply(recipe: str, graph: str, src: Path, work: Path, *, heads: int, hidden: int, head_widths: set[int],
          calibration: list[np.ndarray] | None = None) -> tuple[Path, GraphReport]:
    """Run one recipe on one exported graph; returns the resulting file and what was done. `calibration`:
    the vision tiles a quantized recipe calibrates the vision graph on."""
    if recipe not in RECIPES:
        raise ValueError(f"unknown quantization {recipe!r}; choose one of {RECIPES}")
    if graph == VISION and recipe != "float32":
        if calibration is None:
            raise ValueError(f"{recipe}: the vision graph is calibrated; pass its calibration tiles")
        work.mkdir(parents=True, exist_ok=True)
        out = calibrated_int8_vision(src, work / f"{graph}.{recipe}.onnx", calibration)
        return out, GraphReport(fusions={}, quantized_ops=_count_ops(out, QUANT_OPS))
    fused_path = src.with_name(f"{graph}.fused.onnx")
    fusions = optimize(src, fused_path, graph, heads, hidden)
    if recipe == "float32":
        out = fused_path
    else:
        work.mkdir(parents=True, exist_ok=True)
        out = work / f"{graph}.{recipe}.onnx"
        if recipe == "int4":
            int4_decoder(fused_path, out, head_widths)
        else:
            int8(fused_path, out)
    return out, GraphReport(fusions=fusions, quantized_ops=_count_ops(out, QUANT_OPS))
