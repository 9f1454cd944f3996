"""What a bundle is on disk: its format name and version, its files, and the quantization recipes it may carry.

A bundle directory (written by `linkvla-export`, read by linkvla.runtime.bundle):
    bundle.json      manifest: action head, model config, codebook, token layout, prompt template, plan schedule, graph
                     table, opset, quantization recipe, source, file sizes and SHA-256 hashes, toolkit version
    vision.onnx  decoder.onnx  prefill.onnx  refine.onnx  decode.onnx   graphs; their weights live in weights.bin
                     (an MLP-head bundle, SimLingo's: vision.onnx  language.onnx  driving.onnx; core/contract.py)
    weights.bin      every weight tensor once (shared by the graphs that use it), 4 KiB aligned
    tokenizer.json   the `tokenizers` file for prompts
    golden.npz       fixed inputs and the PyTorch outputs for them, for `linkvla-export --check`
"""

from __future__ import annotations

import hashlib
from pathlib import Path

BUNDLE_FORMAT = "linkvla-bundle"
# Bump when a bundle written by an older exporter can no longer be read. 2: the decoder graph, which the
# runtime runs for prefill, refinement and decode steps in one session. 3: a quantized bundle's vision graph
# is static int8 (calibrated QuantizeLinear/DequantizeLinear), the one form both engines run fast; version 2
# carried a dynamic-int8 vision graph and a weight-only copy of it (vision_w8) for OpenVINO.
BUNDLE_VERSION = 3
MANIFEST_FILE = "bundle.json"
WEIGHTS_FILE = "weights.bin"
TOKENIZER_FILE = "tokenizer.json"
GOLDEN_FILE = "golden.npz"

RECIPES = ("float32", "int8", "int4")  # docs/export.md, "Quantization", says what each does
# Weights per float scale in the int4 recipe's 4-bit layers (MatMulNBits block_size). 16, not onnxruntime's
# default 32: on the trained default (same weights) block 32 left the C2F mean 1.2 points below float32 and
# block 16 0.5; at real size block 16 costs 5 % more disk and 11 % more resident memory, at no measurable
# speed (docs/model-card.md, the int4 table; docs/notebook/2026-12-17-performance-log.md, "Real size, 2026-12-17: int4 at block 16"). Cached int4 bundles
# are named by it (runtime/bundle_cache.py).
INT4_BLOCK = 16


def sha256(path: Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()
