"""OpenVINO's recipes for the decoder, on the bundle's source weights: the peer rows of `linkvla-bench peers`.

The unified decoder graph (core/contract.py, `decoder`: prompt chunk, refinement block or one token, with
the KV cache as explicit input and output) is exported afresh in float32 and run by OpenVINO's CPU plugin
three ways, each timed on the phases the runtime runs:
  bf16 / f32                 the float32 graph, bf16 where the CPU has it natively (compile_cpu's hint)
  int8 weight compression   nncf.compress_weights (per-channel int8 weights, float activations): what
                            optimum-intel applies to LLMs by default
  static int8               nncf.quantize, transformer preset, the linear layers only (the attention
                            MatMuls left float, as the bundle's vision graph does), calibrated on a few
                            random prompts; on OpenVINO's own model, as nncf's ONNX backend refuses a
                            2 GB+ graph
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from linkvla.core import contract as C
from linkvla.profiling.roofline import median_ms
from linkvla.runtime.openvino_vision import compile_cpu
from linkvla.runtime.phases import decoder_feeds


@dataclass(frozen=True)
class DecoderFeeds:
    """The decoder graph's inputs for a text-only call, with the cache as numpy arrays (runtime/phases.py binds
    onnxruntime's OrtValues instead)."""

    past_names: list[str]
    kv_heads: int
    head_dim: int
    width: int

    def empty_cache(self) -> list[np.ndarray]:
        return [np.zeros((1, self.kv_heads, 0, self.head_dim), np.float32) for _ in self.past_names]

    def __call__(self, ids: np.ndarray, start: int, past: list[np.ndarray], *, block: bool, action_rows, text_rows) -> dict:
        return {**decoder_feeds(ids, np.arange(start, start + len(ids)), block=block, action_rows=action_rows,
                                text_rows=text_rows, width=self.width), **dict(zip(self.past_names, past, strict=True))}

    def prompt(self, ids: np.ndarray) -> dict:
        """A prompt from an empty cache, its last two rows read as the goal tokens are."""
        p = len(ids)
        return self(ids, 0, self.empty_cache(), block=False, action_rows=[p - 2, p - 1], text_rows=[p - 1])


class OpenVinoDecoder:
    """The decoder graph compiled by OpenVINO."""

    def __init__(self, model, threads: int, feeds: DecoderFeeds):
        compiled, self.precision = compile_cpu(model, threads)
        self.request, self.feeds = compiled.create_infer_request(), feeds

    def run(self, ids: np.ndarray, start: int, past: list[np.ndarray], *, block: bool, action_rows, text_rows):
        return self.infer(self.feeds(ids, start, past, block=block, action_rows=action_rows, text_rows=text_rows))

    def infer(self, feeds: dict) -> tuple[np.ndarray, list[np.ndarray]]:
        """-> (action logits, present cache)"""
        out = self.request.infer(feeds)
        by_name = {k.get_any_name(): v for k, v in out.items()}
        present = [by_name[n.replace(C.PAST, C.PRESENT, 1)].copy() for n in self.feeds.past_names]
        return by_name[C.ACTION_LOGITS], present

    def phases(self, ids: np.ndarray, coarse_ids: np.ndarray, runs: int) -> dict:
        """prefill of `ids` in one call, the 30-token refinement block on its cache, one decode step: ms p50."""
        p, n = len(ids), len(coarse_ids)
        _, cache = self.infer(self.feeds.prompt(ids))
        return {
            "prefill_ms": median_ms(lambda: self.infer(self.feeds.prompt(ids)), runs),
            "refine_ms": median_ms(lambda: self.run(coarse_ids, p, cache, block=True, action_rows=np.arange(n), text_rows=[]),
                                   runs),
            "decode_step_ms": median_ms(lambda: self.run(np.array([5]), p, cache, block=False, action_rows=[], text_rows=[0]),
                                        runs),
        }


def decoder_peers(model, work: Path, threads: int, ids: np.ndarray, coarse_ids: np.ndarray, runs: int,
                  calibration_prompts: int = 3) -> dict:
    """name -> phases (ms) of each OpenVINO recipe on `model`'s decoder (model: the bundle's source LinkVLA)."""
    import nncf
    import onnx
    import openvino as ov
    from linkvla.export.onnx_export import export_graph
    from linkvla.export.quantize import attention_matmuls

    cfg, lc = model.cfg, model.cfg.language
    raw = export_graph(model, C.DECODER, work / "decoder.onnx")
    proto = onnx.load(str(raw), load_external_data=False)
    attention = attention_matmuls(proto)
    past_names = [i.name for i in proto.graph.input if C.is_cache(i.name)]
    feeds = DecoderFeeds(past_names=past_names, kv_heads=lc.kv_heads, head_dim=lc.head_dim, width=lc.hidden)
    core = ov.Core()
    rng = np.random.default_rng(1)
    calibration = [feeds.prompt(rng.integers(0, cfg.layout.text_vocab, len(ids))) for _ in range(calibration_prompts)]
    recipes = {  # {p}: the precision compile_cpu chose, bf16 where the CPU has it natively, else f32
        "openvino {p} (float32 graph)": lambda: core.read_model(str(raw)),
        "openvino {p} + nncf int8 weight compression": lambda: nncf.compress_weights(core.read_model(str(raw))),
        "openvino nncf static int8, linear layers ({p} attention)": lambda: nncf.quantize(
            core.read_model(str(raw)), nncf.Dataset(calibration), model_type=nncf.ModelType.TRANSFORMER,
            subset_size=calibration_prompts, ignored_scope=nncf.IgnoredScope(names=attention, validate=False)),
    }
    out = {}
    for name, build in recipes.items():  # one compiled model at a time: each holds its own copy of the weights
        decoder = OpenVinoDecoder(build(), threads, feeds)
        out[name.format(p=decoder.precision)] = decoder.phases(ids, coarse_ids, runs)
        del decoder
    return out
