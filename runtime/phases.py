"""The plan's phases over onnxruntime sessions, numpy in and out (the engine of the runtime issue builds on these).

    encode_image   tiles (N, 3, S, S)                          -> image embeddings (N * tokens_per_tile, A)
    prefill        prompt ids + image rows [| past]            -> goal logits (2, K), last logits (V,), cache
    refine         30 coarse codebook indices | prompt cache   -> 30 refined indices, their logits
    decode_step    one vocabulary id | cache                   -> logits (V,), cache
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import onnxruntime as ort

from .bundle import Bundle
from .codebook import coarse_trajectory

Cache = list[np.ndarray]  # past/present tensors in graph order: key.0, value.0, key.1, ...


def session_options(threads: int) -> ort.SessionOptions:
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1  # the graphs are chains; a second pool would only contend for the cores
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return so


@dataclass
class PlanTokens:
    endpoints: np.ndarray  # (2,) codebook indices: path end, speed end
    coarse: np.ndarray  # (n,) C2F only
    tokens: np.ndarray  # (n,) path then speed


class Phases:
    def __init__(self, bundle: Bundle, threads: int = 2):
        self.bundle = bundle
        self.layout = bundle.layout
        self.codebook = bundle.codebook
        so = session_options(threads)
        self.sessions = {
            name: ort.InferenceSession(str(bundle.graph_file(name)), so, providers=["CPUExecutionProvider"])
            for name in ("vision", "prefill", "refine", "decode")
        }
        cache = [io for io in bundle.graph_io("prefill")["inputs"] if io["name"].startswith("past_")]
        self.past_names = [c["name"] for c in cache]
        self.cache_shape = cache[0]["shape"]  # [1, Hkv, "past", hd]
        self.n_path, self.n_speed = bundle.plan["n_path"], bundle.plan["n_speed"]
        self.width = bundle.graph_io("prefill")["inputs"][1]["shape"][1]  # A, the rows of image_embeds

    def empty_cache(self) -> Cache:
        _, hkv, _, hd = self.cache_shape
        return [np.zeros((1, hkv, 0, hd), np.float32) for _ in self.past_names]

    def _run(self, graph: str, feed: dict, past: Cache) -> list[np.ndarray]:
        feed.update(zip(self.past_names, past, strict=True))
        return self.sessions[graph].run(None, feed)

    # ---- phases ------------------------------------------------------------------------------------
    def encode_image(self, pixels: np.ndarray) -> np.ndarray:
        return self.sessions["vision"].run(None, {"pixel_values": pixels.astype(np.float32, copy=False)})[0]

    def prefill(self, ids: np.ndarray, image_embeds: np.ndarray, image_positions: np.ndarray, start: int, past: Cache):
        t = len(ids)
        out = self._run("prefill", {
            "input_ids": ids.reshape(1, t).astype(np.int64),
            "image_embeds": image_embeds,
            "image_positions": image_positions.astype(np.int64),
            "position_ids": np.arange(start, start + t, dtype=np.int64)[None],
        }, past)
        return out[0][0], out[1][0], out[2:]  # (2, K), (V,), present

    def refine(self, coarse: np.ndarray, start: int, past: Cache) -> tuple[np.ndarray, np.ndarray]:
        n = len(coarse)
        out = self._run("refine", {
            "coarse_tokens": coarse.reshape(1, n).astype(np.int64),
            "position_ids": np.arange(start, start + n, dtype=np.int64)[None],
        }, past)
        return out[0][0], out[1][0]  # (n,), (n, K)

    def decode_step(self, token_id: int, position: int, past: Cache) -> tuple[np.ndarray, Cache]:
        out = self._run("decode", {
            "input_ids": np.array([[token_id]], np.int64), "position_ids": np.array([[position]], np.int64),
        }, past)
        return out[0][0], out[1:]

    # ---- the two plans (export/generate.py is their torch twin) --------------------------------------
    def _prefill_prompt(self, pixels, ids, image_positions):
        goal_logits, _, cache = self.prefill(ids, self.encode_image(pixels), image_positions, 0, self.empty_cache())
        return goal_logits.argmax(-1), cache

    def plan_c2f(self, pixels: np.ndarray, ids: np.ndarray, image_positions: np.ndarray) -> PlanTokens:
        endpoints, cache = self._prefill_prompt(pixels, ids, image_positions)
        end_path, end_speed = self.codebook.decode(endpoints)
        coarse = self.codebook.encode(np.concatenate([coarse_trajectory(end_path, self.n_path),
                                                      coarse_trajectory(end_speed, self.n_speed)]))
        refined, _ = self.refine(coarse, len(ids), cache)
        return PlanTokens(endpoints=endpoints, coarse=coarse, tokens=refined)

    def plan_ar(self, pixels: np.ndarray, ids: np.ndarray, image_positions: np.ndarray) -> PlanTokens:
        endpoints, cache = self._prefill_prompt(pixels, ids, image_positions)
        no_image = (np.zeros((0, self.width), np.float32), np.zeros(0, np.int64))
        goal_logits, _, cache = self.prefill(self.layout.action_ids(endpoints), *no_image, len(ids), cache)
        generated = [int(goal_logits[-1].argmax())]
        pos = len(ids) + 2
        lay = self.layout
        while len(generated) < self.n_path - 1 + self.n_speed - 1:
            logits, cache = self.decode_step(int(lay.action_ids(generated[-1])), pos, cache)
            generated.append(int(logits[lay.action_start : lay.action_stop].argmax()))
            pos += 1
        tokens = generated[: self.n_path - 1] + [int(endpoints[0])] + generated[self.n_path - 1 :] + [int(endpoints[1])]
        return PlanTokens(endpoints=endpoints, coarse=np.zeros(0, np.int64), tokens=np.array(tokens, np.int64))
