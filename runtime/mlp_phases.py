"""The MLP head's plan (SimLingo) over onnxruntime sessions, top to bottom (export/simlingo_plan.py is its twin).

    encode_image   tiles (N, 3, S, S)                                  -> image embeddings (N * tokens_per_tile, A)
    prefill        prompt ids + image rows + target points             -> last logits (V,), cache (in chunks, as LinkVLA's)
    answer         greedy text tokens up to the stop token (kept), each one decode step on the cache
    drive          the Q queries after prompt and answer | cache       -> path (R, 2), speed waypoints (W, 2)

Every input and output is bound by its name in the bundle's contract table (linkvla.core.contract,
mlp_graph_table). The cache stays in onnxruntime OrtValues between calls, as in runtime/phases.py.
"""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
from linkvla.core import contract as C
from linkvla.core.simlingo_prompt import SimLingoPrompt

from .bundle import Bundle, BundleError
from .openvino_vision import BACKENDS, OpenVinoVision
from .phases import (
    DEFAULT_PREFILL_CHUNK,
    DEFAULT_SPIN,
    MIN_PREFILL_CHUNK,
    Cache,
    Timer,
    chunk_bounds,
    run_bound,
    session_options,
)

BINDS = {C.VISION: ([C.PIXEL_VALUES], [C.IMAGE_EMBEDS]),
         C.LANGUAGE: ([C.INPUT_IDS, C.IMAGE_EMBEDS, C.IMAGE_POSITIONS, C.TARGET_POINTS, C.TARGET_POSITIONS,
                       C.POSITION_IDS], [C.LAST_LOGITS]),
         C.DRIVING: ([C.POSITION_IDS], [C.PATH, C.SPEED_WAYPOINTS])}


class MlpPhases:
    def __init__(self, bundle: Bundle, threads: int = 2, vision: str = "onnxruntime", spin: str = DEFAULT_SPIN,
                 prefill_chunk: int | None = DEFAULT_PREFILL_CHUNK):
        """prefill_chunk: the prompt as causal chunks of at most this many tokens (None: one call), as
        runtime/phases.py prefills LinkVLA's."""
        if vision not in BACKENDS:
            raise ValueError(f"the vision backend must be one of {BACKENDS}, got {vision!r}")
        if prefill_chunk is not None and prefill_chunk < MIN_PREFILL_CHUNK:
            raise ValueError(f"prefill_chunk must be >= {MIN_PREFILL_CHUNK} tokens or None, got {prefill_chunk}")
        self.bundle, self.prefill_chunk = bundle, prefill_chunk
        self._openvino = OpenVinoVision(bundle, threads) if vision == "openvino" else None
        self.backends = {"vision": vision if self._openvino is None else f"openvino {self._openvino.precision}",
                         "decoder": "onnxruntime"}
        graphs = (C.LANGUAGE, C.DRIVING) if self._openvino else (C.VISION, C.LANGUAGE, C.DRIVING)
        so = session_options(threads, spin)
        self.sessions = {g: ort.InferenceSession(str(bundle.graph_file(g)), so, providers=["CPUExecutionProvider"])
                         for g in graphs}
        self._check_names()
        inputs = {io["name"]: io for io in bundle.graph_io(C.LANGUAGE)["inputs"]}
        self.past_names = [n for n in inputs if n.startswith(C.PAST + "_")]
        _, self.kv_heads, _, self.head_dim = inputs[self.past_names[0]]["shape"]
        self.width = inputs[C.IMAGE_EMBEDS]["shape"][1]
        self.n_queries = bundle.graph_io(C.DRIVING)["inputs"][0]["shape"][1]
        self.outputs = {g: [o["name"] for o in bundle.graph_io(g)["outputs"]] for g in graphs}

    def _check_names(self) -> None:
        for graph, session in self.sessions.items():
            ins, outs = BINDS[graph]
            table = self.bundle.graph_io(graph)
            listed = {kind: [io["name"] for io in table[kind]] for kind in ("inputs", "outputs")}
            opened = {"inputs": [i.name for i in session.get_inputs()], "outputs": [o.name for o in session.get_outputs()]}
            missing = [n for n in ins if n not in listed["inputs"]] + [n for n in outs if n not in listed["outputs"]]
            if missing or any(sorted(listed[k]) != sorted(opened[k]) for k in listed):
                raise BundleError(f"{graph}: the bundle's contract table {listed} does not give the names this runtime "
                                  f"binds ({ins} -> {outs}) or differs from the graph file; re-export the bundle")

    def empty_cache(self) -> Cache:
        empty = np.zeros((1, self.kv_heads, 0, self.head_dim), np.float32)
        return [ort.OrtValue.ortvalue_from_numpy(empty) for _ in self.past_names]

    def _run(self, graph: str, feeds: dict[str, np.ndarray], past: Cache) -> tuple[dict[str, np.ndarray], Cache]:
        return run_bound(self.sessions[graph], feeds, self.past_names, past, self.outputs[graph])

    # ---- phases ------------------------------------------------------------------------------------
    def encode_image(self, pixels: np.ndarray) -> np.ndarray:
        if self._openvino is not None:
            return self._openvino(pixels)
        session, tiles = self.sessions[C.VISION], np.ascontiguousarray(pixels, np.float32)
        return np.concatenate([session.run([C.IMAGE_EMBEDS], {C.PIXEL_VALUES: tiles[i : i + 1]})[0]
                               for i in range(len(tiles))])

    def language(self, ids, start: int, past: Cache, image_embeds=None, image_positions=None, target_points=None,
                 target_positions=None) -> tuple[np.ndarray, Cache]:
        """T tokens at positions start.. (image rows and target points where given) -> last logits (V,), cache."""
        t = len(ids)
        out, present = self._run(C.LANGUAGE, {
            C.INPUT_IDS: np.ascontiguousarray(ids, np.int64).reshape(1, t),
            C.IMAGE_EMBEDS: np.ascontiguousarray(np.zeros((0, self.width)) if image_embeds is None else image_embeds, np.float32),
            C.IMAGE_POSITIONS: np.ascontiguousarray(np.zeros(0) if image_positions is None else image_positions, np.int64),
            C.TARGET_POINTS: np.ascontiguousarray(np.zeros((0, 2)) if target_points is None else target_points, np.float32),
            C.TARGET_POSITIONS: np.ascontiguousarray(np.zeros(0) if target_positions is None else target_positions, np.int64),
            C.POSITION_IDS: np.arange(start, start + t, dtype=np.int64)[None],
        }, past)
        return out[C.LAST_LOGITS][0], present

    def prefill(self, prompt: SimLingoPrompt, image_embeds: np.ndarray) -> tuple[np.ndarray, Cache]:
        """The prompt from an empty cache -> last logits (V,), cache; with prefill_chunk, as consecutive causal
        chunks (chunk_bounds), each with the image rows and target points that fall inside it."""
        cache = self.empty_cache()
        image_positions, target_positions = np.asarray(prompt.image_positions), np.asarray(prompt.target_positions)
        edges = chunk_bounds(len(prompt.ids), self.prefill_chunk)
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            rows, targets = (image_positions >= lo) & (image_positions < hi), (target_positions >= lo) & (target_positions < hi)
            logits, cache = self.language(prompt.ids[lo:hi], lo, cache, image_embeds[rows], image_positions[rows] - lo,
                                          prompt.target_points[targets], target_positions[targets] - lo)
        return logits, cache

    def drive(self, start: int, past: Cache) -> tuple[np.ndarray, np.ndarray]:
        out, _ = self._run(C.DRIVING, {C.POSITION_IDS: np.arange(start, start + self.n_queries, dtype=np.int64)[None]}, past)
        return out[C.PATH][0], out[C.SPEED_WAYPOINTS][0]

    # ---- the plan ------------------------------------------------------------------------------------
    def plan(self, pixels: np.ndarray, prompt: SimLingoPrompt, stop_id: int, max_answer: int,
             timer: Timer | None = None) -> tuple[list[int], np.ndarray, np.ndarray]:
        """-> (answer tokens, the stop token last if reached; path (R, 2); speed waypoints (W, 2))."""
        t = timer or Timer()
        with t("encode_image"):
            image = self.encode_image(pixels)
        with t("prefill"):
            logits, cache = self.prefill(prompt, image)
        return self.after_prompt(logits, cache, len(prompt.ids), stop_id, max_answer, t)

    def after_prompt(self, logits: np.ndarray, cache: Cache, pos: int, stop_id: int, max_answer: int,
                     timer: Timer | None = None) -> tuple[list[int], np.ndarray, np.ndarray]:
        """The answer and the drive after a prompt of `pos` tokens whose last logits and cache these are (the cache
        is left as it was, so one prompt can be continued more than once)."""
        t = timer or Timer()
        answer = []
        with t("answer"):
            while len(answer) < max_answer:
                token = int(logits.argmax())
                answer.append(token)
                logits, cache = self.language(np.array([token]), pos, cache)
                pos += 1
                if token == stop_id:
                    break
        with t("drive"):
            path, speed = self.drive(pos, cache)
        return answer, path, speed
