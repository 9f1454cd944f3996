"""The plan's phases over onnxruntime sessions, top to bottom (export/generate.py is their PyTorch twin).

    encode_image   tiles (N, 3, S, S)                          -> image embeddings (N * tokens_per_tile, A)
    prefill        prompt ids + image rows [| cache]           -> goal logits (2, K), last logits (V,), cache
    refine         30 coarse codebook indices | prompt cache   -> 30 refined indices, their logits
    decode_step    one vocabulary id | cache                   -> logits (V,), cache

The KV cache lives in onnxruntime OrtValues: each call binds the previous call's present tensors as its
past inputs (IOBinding), so the cache never round-trips through numpy. What still copies: each graph's
Concat of past and new keys/values into a fresh present tensor (O(past) per layer per call, inherent to a
past/present contract; a fixed-capacity cache updated in place needs onnxruntime's GroupQueryAttention),
and the small logits outputs, which come back as numpy.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import numpy as np
import onnxruntime as ort

from .bundle import Bundle
from .codebook import coarse_trajectory

Cache = list[ort.OrtValue]  # past/present tensors in graph order: key.0, value.0, key.1, ...


def session_options(threads: int) -> ort.SessionOptions:
    """One pool of `threads` per session, not spinning.

    Four sessions share two cores; a pool that spins after its graph finishes takes the core the next
    phase needs (tiny default, median C2F plan: 15.4 ms spinning, 4.5 ms not). onnxruntime's process-wide
    pool is faster still (3.5 ms) but, once created, forces every other session in the process onto it,
    including a user's own models, so it is not what a library should switch on (docs/runtime.md).
    """
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1  # each graph is a chain: no inter-op parallelism to exploit
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    return so


@dataclass
class Timer:
    """Milliseconds per phase; a phase that runs several times (decode steps) accumulates."""

    ms: dict[str, float] = field(default_factory=dict)

    @contextlib.contextmanager
    def __call__(self, phase: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.ms[phase] = self.ms.get(phase, 0.0) + (time.perf_counter() - t0) * 1e3

    def with_total(self) -> dict[str, float]:
        """The phases' milliseconds plus their sum as "total"."""
        return {**self.ms, "total": sum(self.ms.values())}


@dataclass
class PlanTokens:
    endpoints: np.ndarray  # (2,) codebook indices: path end, speed end
    coarse: np.ndarray  # (n,) C2F only
    tokens: np.ndarray  # (n,) path then speed
    commentary: list[int] = field(default_factory=list)  # token ids, without the stop token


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
        _, self.kv_heads, _, self.head_dim = cache[0]["shape"]
        self.width = bundle.graph_io("prefill")["inputs"][1]["shape"][1]  # A, the rows of image_embeds
        self.n_path, self.n_speed = bundle.plan["n_path"], bundle.plan["n_speed"]
        self.outputs = {name: [o["name"] for o in bundle.graph_io(name)["outputs"]] for name in self.sessions}

    def empty_cache(self) -> Cache:
        empty = np.zeros((1, self.kv_heads, 0, self.head_dim), np.float32)
        return [ort.OrtValue.ortvalue_from_numpy(empty) for _ in self.past_names]

    def _run(self, graph: str, feeds: dict[str, np.ndarray], past: Cache) -> tuple[list[np.ndarray], Cache]:
        """Bind numpy feeds and the cache, run, return (non-cache outputs as numpy, present cache)."""
        session = self.sessions[graph]
        io = session.io_binding()
        for name, value in feeds.items():
            io.bind_cpu_input(name, value)
        for name, value in zip(self.past_names, past, strict=True):
            io.bind_ortvalue_input(name, value)
        for name in self.outputs[graph]:
            io.bind_output(name, "cpu")
        session.run_with_iobinding(io)
        values = io.get_outputs()
        n_plain = sum(1 for name in self.outputs[graph] if not name.startswith("present_"))
        return [v.numpy() for v in values[:n_plain]], list(values[n_plain:])

    # ---- phases ------------------------------------------------------------------------------------
    def encode_image(self, pixels: np.ndarray) -> np.ndarray:
        return self.sessions["vision"].run(None, {"pixel_values": np.ascontiguousarray(pixels, np.float32)})[0]

    def prefill(self, ids: np.ndarray, image_embeds: np.ndarray, image_positions: np.ndarray, start: int, past: Cache):
        t = len(ids)
        (goal, last), present = self._run("prefill", {
            "input_ids": np.ascontiguousarray(ids, np.int64).reshape(1, t),
            "image_embeds": np.ascontiguousarray(image_embeds, np.float32),
            "image_positions": np.ascontiguousarray(image_positions, np.int64),
            "position_ids": np.arange(start, start + t, dtype=np.int64)[None],
        }, past)
        return goal[0], last[0], present  # (2, K), (V,), cache

    def refine(self, coarse: np.ndarray, start: int, past: Cache) -> tuple[np.ndarray, np.ndarray]:
        n = len(coarse)
        (tokens, logits), _ = self._run("refine", {
            "coarse_tokens": np.ascontiguousarray(coarse, np.int64).reshape(1, n),
            "position_ids": np.arange(start, start + n, dtype=np.int64)[None],
        }, past)
        return tokens[0], logits[0]  # (n,), (n, K)

    def decode_step(self, token_id: int, position: int, past: Cache) -> tuple[np.ndarray, Cache]:
        (logits,), present = self._run("decode", {
            "input_ids": np.array([[token_id]], np.int64), "position_ids": np.array([[position]], np.int64),
        }, past)
        return logits[0], present

    def _no_image(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((0, self.width), np.float32), np.zeros(0, np.int64)

    # ---- plans ---------------------------------------------------------------------------------------
    def plan_c2f(self, pixels, ids, image_positions, timer: Timer | None = None) -> PlanTokens:
        t = timer or Timer()
        goal_logits, _, cache = self._prompt(pixels, ids, image_positions, t)
        return self._c2f_after_goals(goal_logits, cache, len(ids), t)

    def plan_ar(self, pixels, ids, image_positions, timer: Timer | None = None) -> PlanTokens:
        t = timer or Timer()
        goal_logits, _, cache = self._prompt(pixels, ids, image_positions, t)
        return self._ar_after_goals(goal_logits, cache, len(ids), t)

    def plan_cot(self, pixels, ids_open, image_positions, stop_ids: tuple[int, ...], max_tokens: int,
                 plan: str = "c2f", timer: Timer | None = None) -> PlanTokens:
        """Commentary first (greedy over text tokens and the path-goal token), then the goals, then the plan."""
        t = timer or Timer()
        _, last, cache = self._prompt(pixels, ids_open, image_positions, t)
        lay = self.layout
        with t("commentary"):
            words, cache, pos = self._greedy_text(last, cache, len(ids_open), stop_ids, max_tokens, goal=True)
        with t("prefill_goals"):
            goal_logits, _, cache = self.prefill(np.array([lay.path_goal, lay.waypoint_goal]), *self._no_image(), pos, cache)
        after = self._c2f_after_goals if plan == "c2f" else self._ar_after_goals
        tokens = after(goal_logits, cache, pos + 2, t)
        tokens.commentary = words
        return tokens

    def describe(self, pixels, ids, image_positions, stop_ids: tuple[int, ...], max_tokens: int,
                 timer: Timer | None = None) -> list[int]:
        """Action understanding: a prompt that holds a trajectory's tokens -> greedy caption (text tokens)."""
        t = timer or Timer()
        _, last, cache = self._prompt(pixels, ids, image_positions, t)
        with t("caption"):
            words, _, _ = self._greedy_text(last, cache, len(ids), stop_ids, max_tokens, goal=False)
        return words

    def _greedy_text(self, last, cache, pos, stop_ids, max_tokens, goal: bool):
        """Greedy decoding over the text tokens (and the path-goal token if `goal`) until a stop id; the stop
        id is not returned. -> (tokens, cache, next position)."""
        allowed = np.zeros(self.layout.vocab_size, bool)
        allowed[: self.layout.text_vocab] = True
        allowed[self.layout.path_goal] = goal
        words: list[int] = []
        while len(words) < max_tokens:
            nxt = int(np.where(allowed, last, -np.inf).argmax())
            if nxt in stop_ids:
                break
            words.append(nxt)
            last, cache = self.decode_step(nxt, pos, cache)
            pos += 1
        return words, cache, pos

    def _prompt(self, pixels, ids, image_positions, t: Timer):
        """The two timed phases every plan starts with -> (goal logits, last-position logits, cache)."""
        with t("encode_image"):
            image = self.encode_image(pixels)
        with t("prefill"):
            return self.prefill(ids, image, image_positions, 0, self.empty_cache())

    def _c2f_after_goals(self, goal_logits, cache, pos, t: Timer) -> PlanTokens:
        with t("interpolate"):
            endpoints = goal_logits.argmax(-1)
            end_path, end_speed = self.codebook.decode(endpoints)
            coarse = self.codebook.encode(np.concatenate([coarse_trajectory(end_path, self.n_path),
                                                          coarse_trajectory(end_speed, self.n_speed)]))
        with t("refine"):
            refined, _ = self.refine(coarse, pos, cache)
        return PlanTokens(endpoints=endpoints, coarse=coarse, tokens=refined)

    def _ar_after_goals(self, goal_logits, cache, pos, t: Timer) -> PlanTokens:
        lay = self.layout
        endpoints = goal_logits.argmax(-1)
        with t("decode"):
            # the endpoints as a 2-token chunk, then p_1..p_19 and s_1..s_9 one token at a time
            goal_logits, _, cache = self.prefill(lay.action_ids(endpoints), *self._no_image(), pos, cache)
            generated = [int(goal_logits[-1].argmax())]
            pos += 2
            while len(generated) < self.n_path - 1 + self.n_speed - 1:
                logits, cache = self.decode_step(int(lay.action_ids(generated[-1])), pos, cache)
                generated.append(int(logits[lay.action_start : lay.action_stop].argmax()))
                pos += 1
        n = self.n_path - 1
        tokens = generated[:n] + [int(endpoints[0])] + generated[n:] + [int(endpoints[1])]
        return PlanTokens(endpoints=endpoints, coarse=np.zeros(0, np.int64), tokens=np.array(tokens, np.int64))
