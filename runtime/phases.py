"""The plan's phases over onnxruntime sessions, top to bottom (export/generate.py is their PyTorch twin).

    encode_image   tiles (N, 3, S, S)                          -> image embeddings (N * tokens_per_tile, A)
    prefill        prompt ids + image rows [| cache]           -> goal logits (2, K), last logits (V,), cache
    refine         30 coarse codebook indices | prompt cache   -> 30 refined indices, their logits
    decode_step    one vocabulary id | cache                   -> logits (V,), cache

The plans (C2F, AR, commentary first) chain these phases as linkvla.core.schedule lays them out, and
every input and output is bound by its name in the bundle's contract table (linkvla.core.contract).
prefill, refine and decode_step all run on the decoder graph in one session (DECODER_MODES); the vision
graph runs on onnxruntime or, with the openvino extra, on OpenVINO (runtime/openvino_vision.py).

The KV cache lives in onnxruntime OrtValues: each call binds the previous call's present tensors as its
past inputs (IOBinding), so the cache never round-trips through numpy. What still copies: each graph's
Concat of past and new keys/values into a fresh present tensor (O(past) per layer per call, inherent to a
past/present contract; a fixed-capacity cache updated in place needs onnxruntime's GroupQueryAttention),
and the small logits outputs, which come back as numpy.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field, replace

import numpy as np
import onnxruntime as ort
from linkvla.core import contract as C
from linkvla.core.schedule import AR_CHUNK, PlanTokens

from .bundle import Bundle, BundleError
from .openvino_vision import BACKENDS, OpenVinoVision

Cache = list[ort.OrtValue]  # past/present tensors in graph order: key.0, value.0, key.1, ...


def decoder_feeds(ids, positions, *, block: bool, action_rows, text_rows, width: int, image_embeds=None,
                  image_positions=None) -> dict[str, np.ndarray]:
    """The decoder graph's inputs but the cache, for one call of T tokens (no image: zero image rows)."""
    t = len(ids)
    return {
        C.INPUT_IDS: np.ascontiguousarray(ids, np.int64).reshape(1, t),
        C.IMAGE_EMBEDS: np.ascontiguousarray(np.zeros((0, width)) if image_embeds is None else image_embeds, np.float32),
        C.IMAGE_POSITIONS: np.ascontiguousarray(np.zeros(0) if image_positions is None else image_positions, np.int64),
        C.POSITION_IDS: np.ascontiguousarray(positions, np.int64).reshape(1, t),
        C.BLOCK: np.array([int(block)], np.int64),
        C.ACTION_ROWS: np.asarray(action_rows, np.int64),
        C.TEXT_ROWS: np.asarray(text_rows, np.int64),
    }


def run_bound(session: ort.InferenceSession, feeds: dict[str, np.ndarray], past_names: list[str], past: Cache,
              outputs: list[str], run_options: ort.RunOptions | None = None) -> tuple[dict[str, np.ndarray], Cache]:
    """Bind numpy feeds and the cache OrtValues by name, run -> (non-cache outputs by name as numpy, present cache,
    left in OrtValues for the next call to bind)."""
    io = session.io_binding()
    for name, value in feeds.items():
        io.bind_cpu_input(name, value)
    for name, value in zip(past_names, past, strict=True):
        io.bind_ortvalue_input(name, value)
    for name in outputs:
        io.bind_output(name, "cpu")
    session.run_with_iobinding(io, run_options)
    values = dict(zip(outputs, io.get_outputs(), strict=True))
    present = [values[name] for name in outputs if name.startswith(C.PRESENT + "_")]
    return {name: v.numpy() for name, v in values.items() if not C.is_cache(name)}, present


# How a session's pool waits for work (session_options): (session.intra_op.allow_spinning,
# session.force_spinning_stop); `linkvla-bench pools` times each
SPIN = {"during-run": ("1", "1"), "never": ("0", "0")}
DEFAULT_SPIN = "during-run"


def session_options(threads: int, spin: str = DEFAULT_SPIN) -> ort.SessionOptions:
    """One pool of `threads` per session, spinning during a run and stopped when the run returns (spin, one of
    SPIN: "never" blocks a worker between operators as well).

    Spinning lets a worker take the next operator without being woken, which counts where a run is many short
    operators (a real-size decode step is about 1,100). A pool that went on spinning after its run would take
    the cores the next phase's session needs (tiny default, C2F plan, 2026-12-12: 15.4 ms with pools left
    spinning, 4.5 ms with none spinning); session.force_spinning_stop ends the spin as the run returns. `linkvla-bench pools` measures
    both settings (docs/runtime.md). onnxruntime's process-wide pool is faster still but, once created, forces
    every other session in the process onto it, including a user's own models, so it is not what a library
    should switch on.
    """
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    if spin not in SPIN:
        raise ValueError(f"spin must be one of {sorted(SPIN)}, got {spin!r}")
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1  # each graph is a chain: no inter-op parallelism to exploit
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    allow, stop = SPIN[spin]
    so.add_session_config_entry("session.intra_op.allow_spinning", allow)
    so.add_session_config_entry("session.force_spinning_stop", stop)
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


# What each graph's phases bind, by the contract's names: (inputs, outputs) besides the cache.
BINDS = {C.VISION: ([C.PIXEL_VALUES], [C.IMAGE_EMBEDS]),
         C.DECODER: ([C.INPUT_IDS, C.IMAGE_EMBEDS, C.IMAGE_POSITIONS, C.POSITION_IDS, C.BLOCK, C.ACTION_ROWS, C.TEXT_ROWS],
                     [C.ACTION_LOGITS, C.TEXT_LOGITS]),
         C.PREFILL: ([C.INPUT_IDS, C.IMAGE_EMBEDS, C.IMAGE_POSITIONS, C.POSITION_IDS], [C.GOAL_LOGITS, C.LAST_LOGITS]),
         C.REFINE: ([C.COARSE_TOKENS, C.POSITION_IDS], [C.REFINED_TOKENS, C.ACTION_LOGITS]),
         C.DECODE: ([C.INPUT_IDS, C.POSITION_IDS], [C.LOGITS])}

MIN_PREFILL_CHUNK = 16
# A 2-tile real-size prompt (~560 tokens) in two chunks: 0.75-0.86x the time of one call on 2 cores, the golden
# logits as close to PyTorch (docs/notebook/2026-12-17-performance-log.md, "Real size, 2026-12-16 (later)"). Shorter prompts: one call.
DEFAULT_PREFILL_CHUNK = 288


def prefill_chunk_setting(value) -> int | None:
    """A prefill chunk as a command line or a profile states it (0: the whole prompt in one call) -> the
    Phases argument; ValueError saying what is expected, worded to follow "expected" or "must be"."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"an integer number of tokens, got {value!r}")
    if value != 0 and value < MIN_PREFILL_CHUNK:
        raise ValueError(f"0 (one call) or >= {MIN_PREFILL_CHUNK} tokens, got {value}")
    return None if value == 0 else value


def chunk_bounds(t: int, chunk: int | None) -> list[int]:
    """[0, ..., t]: the edges of consecutive chunks of at most `chunk` tokens, the last at least 2 (the split
    prefill graph's shortest input, and the two goal rows); one chunk when chunk is None or >= t.

    Why chunk: the causal scores of a T-token prompt are T x T per head, half of them masked, and onnxruntime
    computes (and soft-maxes) all of them; c chunks compute about (c + 1) / 2c of that, and each chunk's
    activations are smaller (docs/notebook/2026-12-17-performance-log.md, "Real size, 2026-12-16 (later)")."""
    if chunk is None or t <= chunk:
        return [0, t]
    edges = list(range(0, t, chunk)) + [t]
    if edges[-1] - edges[-2] < 2:
        del edges[-2]
    return edges


# "unified": the decoder graph serves prefill, refinement and decode steps from one session, so the decoder
# weights are loaded and prepacked once (each onnxruntime session keeps its own copy: docs/facts.md,
# "Deployment"). "split": the prefill, refine and decode graphs, a session each, as a static-shape
# accelerator would run them; `linkvla-export --check` runs the golden cases both ways.
DECODER_MODES = {"unified": (C.DECODER,), "split": (C.PREFILL, C.REFINE, C.DECODE)}


class Phases:
    def __init__(self, bundle: Bundle, threads: int = 2, decoder: str = "unified", vision: str = "onnxruntime",
                 prefill_chunk: int | None = DEFAULT_PREFILL_CHUNK, spin: str = DEFAULT_SPIN):
        """decoder: a DECODER_MODES key; vision: the backend of the vision graph, one of BACKENDS;
        prefill_chunk: run a longer prompt as causal chunks of at most this many tokens (None: one call);
        spin: how the onnxruntime sessions' pools wait for work, a SPIN key (session_options)."""
        if prefill_chunk is not None and prefill_chunk < MIN_PREFILL_CHUNK:
            raise ValueError(f"prefill_chunk must be >= {MIN_PREFILL_CHUNK} tokens or None, got {prefill_chunk}")
        self.prefill_chunk = prefill_chunk
        if decoder not in DECODER_MODES:
            raise ValueError(f"decoder must be one of {sorted(DECODER_MODES)}, got {decoder!r}")
        if vision not in BACKENDS:
            raise ValueError(f"the vision backend must be one of {BACKENDS}, got {vision!r}")
        self.bundle, self.mode = bundle, decoder
        self.layout, self.codebook, self.schedule = bundle.layout, bundle.codebook, bundle.schedule
        self._openvino = OpenVinoVision(bundle, threads) if vision == "openvino" else None
        self.backends = {"vision": vision if self._openvino is None else f"openvino {self._openvino.precision}",
                         "decoder": "onnxruntime"}
        graphs = DECODER_MODES[decoder] if self._openvino else (C.VISION, *DECODER_MODES[decoder])
        missing = [g for g in graphs if g not in bundle.manifest["graphs"]]
        if missing:
            raise BundleError(f"{bundle.path} has no {missing} graph (written by an older linkvla-export); "
                              "re-export the model with this toolkit's linkvla-export")
        so = session_options(threads, spin)
        self.sessions = {name: ort.InferenceSession(str(bundle.graph_file(name)), so, providers=["CPUExecutionProvider"])
                         for name in graphs}
        table = {name: bundle.graph_io(name) for name in graphs}
        self._check_names(table)
        inputs = {io["name"]: io for io in table[DECODER_MODES[decoder][0]]["inputs"]}
        self.past_names = [name for name in inputs if name.startswith(C.PAST + "_")]
        _, self.kv_heads, _, self.head_dim = inputs[self.past_names[0]]["shape"]
        self.width = inputs[C.IMAGE_EMBEDS]["shape"][1]  # A, the rows of image_embeds
        self.outputs = {name: [o["name"] for o in table[name]["outputs"]] for name in graphs}
        # The once-a-frame runs (each vision tile, the prompt's prefill) give their activations back to the
        # system when they finish instead of keeping them in their session's arena, where each would sit
        # under the other's peak (real size: ~230 MB a tile, ~110 MB a 560-token prefill). The refinement and
        # decode steps keep the arena: shrinking it would cost every step.
        self._release = ort.RunOptions()
        self._release.add_run_config_entry("memory.enable_memory_arena_shrinkage", "cpu:0")

    def _check_names(self, table: dict) -> None:
        """Every name the phases bind must be in the bundle's table, and the table must be what the sessions
        opened; otherwise the bundle was written by another exporter."""
        for graph, session in self.sessions.items():
            ins, outs = BINDS[graph]
            listed = {kind: [io["name"] for io in table[graph][kind]] for kind in ("inputs", "outputs")}
            opened = {"inputs": [i.name for i in session.get_inputs()], "outputs": [o.name for o in session.get_outputs()]}
            missing = [n for n in ins if n not in listed["inputs"]] + [n for n in outs if n not in listed["outputs"]]
            if missing or sorted(listed["inputs"]) != sorted(opened["inputs"]) or sorted(listed["outputs"]) != sorted(opened["outputs"]):
                raise BundleError(f"{graph}: the bundle's contract table {listed} does not give the names this runtime "
                                  f"binds ({ins} -> {outs}) or differs from the graph file; re-export the bundle")

    def empty_cache(self) -> Cache:
        empty = np.zeros((1, self.kv_heads, 0, self.head_dim), np.float32)
        return [ort.OrtValue.ortvalue_from_numpy(empty) for _ in self.past_names]

    def _run(self, graph: str, feeds: dict[str, np.ndarray], past: Cache,
             release: bool = False) -> tuple[dict[str, np.ndarray], Cache]:
        """Bind numpy feeds and the cache by name, run -> (non-cache outputs by name as numpy, present cache);
        release: give the run's activations back afterwards (once-a-frame runs)."""
        return run_bound(self.sessions[graph], feeds, self.past_names, past, self.outputs[graph],
                         self._release if release else None)

    def _decoder(self, ids: np.ndarray, positions: np.ndarray, past: Cache, *, block: bool, action_rows, text_rows,
                 image_embeds: np.ndarray | None = None, image_positions: np.ndarray | None = None, release: bool = False):
        """One call of the decoder graph -> (action logits (R, K), unified logits (S, V), present cache)."""
        feeds = decoder_feeds(ids, positions, block=block, action_rows=action_rows, text_rows=text_rows, width=self.width,
                              image_embeds=image_embeds, image_positions=image_positions)
        out, present = self._run(C.DECODER, feeds, past, release)
        return out[C.ACTION_LOGITS][0], out[C.TEXT_LOGITS][0], present

    # ---- phases ------------------------------------------------------------------------------------
    def encode_image(self, pixels: np.ndarray) -> np.ndarray:
        if self._openvino is not None:
            return self._openvino(pixels)
        # One tile a run: a tile's attention (1,025 x 1,025 scores per head) is the largest transient of the
        # frame, and a 2-tile batch holds two; measured the same speed (docs/notebook/2026-12-17-performance-log.md).
        session, tiles = self.sessions[C.VISION], np.ascontiguousarray(pixels, np.float32)
        return np.concatenate([session.run([C.IMAGE_EMBEDS], {C.PIXEL_VALUES: tiles[i : i + 1]}, self._release)[0]
                               for i in range(len(tiles))])

    def prefill(self, ids: np.ndarray, image_embeds: np.ndarray, image_positions: np.ndarray, start: int, past: Cache):
        """A causal run of T >= 2 tokens -> action logits at its last two rows (2, K), unified logits at its
        last row (V,), cache. With prefill_chunk, as consecutive chunks, each after the cache of the ones before."""
        bounds = chunk_bounds(len(ids), self.prefill_chunk)
        if len(bounds) == 2:
            return self._prefill_once(ids, image_embeds, image_positions, start, past)
        image_positions = np.asarray(image_positions)
        for lo, hi in zip(bounds[:-2], bounds[1:-1], strict=True):
            rows = (image_positions >= lo) & (image_positions < hi)
            # the logits of an inner chunk are not read; one graph for every chunk keeps a single session. Its
            # activations stay in the arena for the next chunk, which needs as much; the last one releases them.
            _, _, past = self._prefill_once(ids[lo:hi], image_embeds[rows], image_positions[rows] - lo, start + lo, past,
                                            release=False)
        lo = bounds[-2]
        rows = image_positions >= lo
        return self._prefill_once(ids[lo:], image_embeds[rows], image_positions[rows] - lo, start + lo, past)

    def _prefill_once(self, ids: np.ndarray, image_embeds: np.ndarray, image_positions: np.ndarray, start: int,
                      past: Cache, release: bool = True):
        t = len(ids)
        if self.mode == "unified":
            goal, text, present = self._decoder(ids, np.arange(start, start + t), past, block=False, action_rows=[t - 2, t - 1],
                                                text_rows=[t - 1], image_embeds=image_embeds, image_positions=image_positions,
                                                release=release)
            return goal, text[0], present
        out, present = self._run(C.PREFILL, {
            C.INPUT_IDS: np.ascontiguousarray(ids, np.int64).reshape(1, t),
            C.IMAGE_EMBEDS: np.ascontiguousarray(image_embeds, np.float32),
            C.IMAGE_POSITIONS: np.ascontiguousarray(image_positions, np.int64),
            C.POSITION_IDS: np.arange(start, start + t, dtype=np.int64)[None],
        }, past, release=release)
        return out[C.GOAL_LOGITS][0], out[C.LAST_LOGITS][0], present  # (2, K), (V,), cache

    def refine(self, coarse: np.ndarray, positions: np.ndarray, past: Cache) -> tuple[np.ndarray, np.ndarray]:
        """n coarse codebook indices at `positions`, as one block -> refined indices (n,), action logits (n, K)."""
        n = len(coarse)
        if self.mode == "unified":
            ids = self.layout.action_ids(coarse)
            logits, _, _ = self._decoder(ids, positions, past, block=True, action_rows=np.arange(n), text_rows=[])
            return logits.argmax(-1), logits
        out, _ = self._run(C.REFINE, {
            C.COARSE_TOKENS: np.ascontiguousarray(coarse, np.int64).reshape(1, n),
            C.POSITION_IDS: np.ascontiguousarray(positions, np.int64).reshape(1, n),
        }, past)
        return out[C.REFINED_TOKENS][0], out[C.ACTION_LOGITS][0]  # (n,), (n, K)

    def decode_step(self, token_id: int, position: int, past: Cache) -> tuple[np.ndarray, Cache]:
        """One token -> unified logits (V,), cache."""
        if self.mode == "unified":
            _, text, present = self._decoder(np.array([token_id]), np.array([position]), past, block=False,
                                             action_rows=[], text_rows=[0])
            return text[0], present
        out, present = self._run(C.DECODE, {
            C.INPUT_IDS: np.array([[token_id]], np.int64), C.POSITION_IDS: np.array([[position]], np.int64),
        }, past)
        return out[C.LOGITS][0], present

    def _no_image(self) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((0, self.width), np.float32), np.zeros(0, np.int64)

    # ---- plans ---------------------------------------------------------------------------------------
    def plan_c2f(self, pixels, ids, image_positions, timer: Timer | None = None) -> PlanTokens:
        t = timer or Timer()
        goal_logits, _, cache = self._prompt(pixels, ids, image_positions, t)
        return self.c2f_after_goals(goal_logits, cache, len(ids), t)

    def plan_ar(self, pixels, ids, image_positions, timer: Timer | None = None) -> PlanTokens:
        t = timer or Timer()
        goal_logits, _, cache = self._prompt(pixels, ids, image_positions, t)
        return self.ar_after_goals(goal_logits, cache, len(ids), t)

    def plan_cot(self, pixels, ids_open, image_positions, stop_ids: tuple[int, ...], max_tokens: int,
                 plan: str = "c2f", timer: Timer | None = None) -> PlanTokens:
        """Commentary first (greedy over text tokens and the path-goal token), then the goals, then the plan."""
        t = timer or Timer()
        _, last, cache = self._prompt(pixels, ids_open, image_positions, t)
        lay = self.layout
        with t("commentary"):
            words, cache, pos = self._greedy_text(last, cache, len(ids_open), stop_ids, max_tokens, goal=True)
        goals = np.array([lay.path_goal, lay.waypoint_goal])
        with t("prefill_goals"):
            goal_logits, _, cache = self.prefill(goals, *self._no_image(), pos, cache)
        after = self.c2f_after_goals if plan == "c2f" else self.ar_after_goals
        return replace(after(goal_logits, cache, pos + len(goals), t), commentary=words)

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

    def c2f_after_goals(self, goal_logits, cache, p: int, t: Timer | None = None) -> PlanTokens:
        """The schedule's C2F block after a prompt of p tokens whose cache is `cache` (left as it was, so the
        same prompt cache can also serve ar_after_goals)."""
        t = t or Timer()
        with t("interpolate"):
            endpoints = goal_logits.argmax(-1)
            coarse = self.schedule.coarse(self.codebook, endpoints)
        with t("refine"):
            refined, _ = self.refine(coarse, self.schedule.block_positions(p), cache)
        return PlanTokens(endpoints=endpoints, coarse=coarse, tokens=refined)

    def ar_after_goals(self, goal_logits, cache, p: int, t: Timer | None = None) -> PlanTokens:
        """The schedule's AR chain after a prompt of p tokens: the endpoints as one chunk, then one token a step."""
        t = t or Timer()
        lay, s = self.layout, self.schedule
        endpoints = goal_logits.argmax(-1)
        positions = s.chain_positions(p)
        with t("decode"):
            chunk_logits, _, cache = self.prefill(lay.action_ids(endpoints), *self._no_image(), int(positions[0]), cache)
            generated = [int(chunk_logits[-1].argmax())]
            for pos in positions[AR_CHUNK:]:
                logits, cache = self.decode_step(int(lay.action_ids(generated[-1])), int(pos), cache)
                generated.append(int(logits[lay.action_start : lay.action_stop].argmax()))
        return PlanTokens(endpoints=endpoints, coarse=np.zeros(0, np.int64), tokens=s.assemble(endpoints, generated))
