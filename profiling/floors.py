"""Each phase's floor: the least time this CPU could take for the work the phase's graph does.

Notation (the bundle's manifest, `model` and `layout`):
    S, p     tile side, patch side          t = 1 + (S / p)^2   vision tokens of a tile (the class token first)
    d, f     vision width, MLP width        L_v                 vision blocks
    a, I     decoder width, MLP width       kv = a / heads * kv_heads   the key (and value) width
    L        decoder layers                 V_t, K'             text vocabulary; action rows of the head (K + 2)
    P, n     cached tokens, new tokens      T                   the prompt's tokens

The work is counted from the dimensions, in three kinds, because the kinds run at different rates:
    linear   FLOPs of the weight GEMMs (2 per multiply-add): int8 GEMMs in a quantized bundle, float32 otherwise
    attn     FLOPs of QK^T and softmax(.)V, which every recipe leaves in float32
    bytes    what the phase must read at least once: its weights at the recipe's bytes a weight, and the KV cache
The floor is max(linear / int8-or-float32 rate + attn / float32 rate, bytes / bandwidth), rates from the
roofline (profiling/roofline.py) measured on the same cores and threads, each of the engine that runs the phase's
graph: the vision graph on OpenVINO is held to OpenVINO's GEMM rates, everything else to onnxruntime's. Norms,
softmax itself, rotary and the elementwise rest are not counted: a floor is a bound the phase cannot beat, not a
prediction.

What each phase's graph computes:
    encode_image   per tile (the runtime runs one tile a call): the patch Conv 2 (t-1) 3p^2 d; per block
                   2 t (4 d^2 + 2 d f) linear and 4 t^2 d attention; the projector on the (t-1)/4 shuffled rows,
                   2 (t-1)/4 (4d a + a^2)
    prefill        per chunk of n on P: 2 n w_l linear and 4 L n (P + n) a attention (the graph computes every
                   score, the mask only hides some), w_l = L (2 a^2 + 2 a kv + 3 a I); then the heads, 2 rows of
                   K' (the goal tokens) and 1 row of V_t + K' (the unified logits)
    refine         the same with n = 30 on the prompt's cache, and the action head on all 30 rows
    decode_step    n = 1 on the prompt's cache, both heads on the one row (commentary, AR, --explain)
An MLP-head (SimLingo) bundle has no action rows: its prefill is one call with the text head on the last row,
    answer         each of its A tokens a decode step of n = 1 on the cache so far, the text head on the row
    drive          n = 30 queries on the cache of prompt and answer; the route and speed MLPs are a few MFLOPs
"""

from __future__ import annotations

from dataclasses import dataclass

from linkvla.core.bundle_format import INT4_BLOCK
from linkvla.core.contract import MLP
from linkvla.core.schedule import N_PATH, N_SPEED
from linkvla.core.vocab import N_GOAL_TOKENS
from linkvla.runtime.phases import DEFAULT_PREFILL_CHUNK, chunk_bounds

N_REFINE = N_PATH + N_SPEED  # the refinement block's rows
CACHE_BYTES = 4  # the KV cache is float32 in every recipe (core/contract.py)


@dataclass(frozen=True)
class Work:
    """What a phase computes and reads (module docstring)."""

    linear_flops: float
    attn_flops: float
    bytes: float

    def __add__(self, other: "Work") -> "Work":
        return Work(self.linear_flops + other.linear_flops, self.attn_flops + other.attn_flops, self.bytes + other.bytes)


@dataclass(frozen=True)
class Roofline:
    """This CPU's rates, as profiling/roofline.py measures them: onnxruntime's GEMMs, and OpenVINO's where the
    vision graph runs there (its float rate at the precision that backend computes in: bf16 where the CPU has it
    natively, else float32)."""

    float32_tops: float
    int8_tops: float
    memory_gb_s: float
    openvino_float_tops: float | None = None
    openvino_int8_tops: float | None = None

    def gemm_tops(self, engine: str) -> tuple[float, float]:
        """(float, int8) tera-operations a second of `engine`'s GEMMs."""
        if engine == "onnxruntime":
            return self.float32_tops, self.int8_tops
        if engine != "openvino":
            raise ValueError(f"no GEMM rates for engine {engine!r}; engines are onnxruntime, openvino")
        if self.openvino_float_tops is None or self.openvino_int8_tops is None:
            raise ValueError("this roofline has no OpenVINO rates: measure it with openvino installed "
                             "(pip install 'linkvla-edge[openvino]'), or give a `linkvla-bench roofline` report that has them")
        return self.openvino_float_tops, self.openvino_int8_tops


def bracket(before: Roofline, after: Roofline) -> tuple[Roofline, float]:
    """Two probes of one run, before and after its frames -> (their mean, their spread: the largest relative
    difference of any rate, (high - low) / low). A shared machine's speed moves over minutes (here by up to
    1.5x), and the frames ran between the two probes."""
    mean, spread = {}, 0.0
    for name, a in vars(before).items():
        b = getattr(after, name)
        if a is None or b is None:
            mean[name] = None
            continue
        mean[name] = (a + b) / 2
        spread = max(spread, abs(a - b) / min(a, b))
    return Roofline(**mean), spread


def weight_bytes(recipe: str) -> tuple[float, float, float]:
    """Bytes a weight of (the vision graph, the decoder layers, the heads) in a bundle of this recipe. int8 and
    int4 bundles keep the vision graph and the heads at int8 (docs/export.md); int4's layers are 4-bit with one
    float32 scale per block of INT4_BLOCK weights."""
    if recipe == "float32":
        return 4.0, 4.0, 4.0
    if recipe == "int8":
        return 1.0, 1.0, 1.0
    if recipe == "int4":
        return 1.0, 0.5 + 4 / INT4_BLOCK, 1.0
    raise ValueError(f"no weight size for recipe {recipe!r}; recipes are float32, int8, int4")


def phase_work(manifest: dict, prompt_tokens: int, prefill_chunk: int | None = DEFAULT_PREFILL_CHUNK,
               answer_tokens: int = 0) -> dict[str, Work]:
    """phase -> its Work, for a frame of the manifest's tiles and a prompt of `prompt_tokens` (module docstring);
    answer_tokens: an MLP-head bundle's answer, as long as the frame's was."""
    m = manifest["model"]
    v, lang = m["vision"], m["language"]
    b_vis, b_layer, b_head = weight_bytes(manifest["quantization"]["recipe"])
    tiles = manifest["image"]["tiles_per_frame"]

    s, p, d, f = v["image_size"], v["patch_size"], v["hidden"], v["mlp"]
    t = 1 + (s // p) ** 2
    a, i, layers = lang["hidden"], lang["intermediate"], lang["layers"]
    kv = a // lang["heads"] * lang["kv_heads"]
    rows = (t - 1) // 4  # pixel shuffle: 2 x 2 patches into one row of width 4d
    vision_weights = 3 * p * p * d + v["layers"] * (4 * d * d + 2 * d * f) + 4 * d * a + a * a
    vision_linear = 2 * (t - 1) * 3 * p * p * d + v["layers"] * 2 * t * (4 * d * d + 2 * d * f) + 2 * rows * (4 * d * a + a * a)
    tile = Work(vision_linear, v["layers"] * 4 * t * t * d, vision_weights * b_vis)

    w_l = layers * (2 * a * a + 2 * a * kv + 3 * a * i)  # the decoder layers' weights

    def chunk(n: int, past: int) -> Work:
        return Work(2 * n * w_l, layers * 4 * n * (past + n) * a,
                    w_l * b_layer + 2 * layers * kv * (past + n) * CACHE_BYTES)

    vision = Work(tiles * tile.linear_flops, tiles * tile.attn_flops, tiles * tile.bytes)
    if manifest.get("head") == MLP:
        text = Work(2 * a * lang["text_vocab"], 0.0, a * lang["text_vocab"] * b_head)  # the text head on one row
        answer = Work(0.0, 0.0, 0.0)
        for k in range(answer_tokens):
            answer = answer + chunk(1, prompt_tokens + k) + text
        return {"encode_image": vision, "prefill": chunk(prompt_tokens, 0) + text, "answer": answer,
                "drive": chunk(N_REFINE, prompt_tokens + answer_tokens)}
    k_rows = manifest["layout"]["n_action"] + N_GOAL_TOKENS  # head_action's rows
    v_text = manifest["layout"]["text_vocab"]

    def head(action_rows: int, text_rows: int) -> Work:
        text = text_rows > 0
        # a text row's logits are the unified vocabulary's, both heads (model.text_logits)
        return Work(2 * a * (action_rows * k_rows + text_rows * (v_text + k_rows)), 0.0,
                    a * (k_rows + (v_text if text else 0)) * b_head)

    edges = chunk_bounds(prompt_tokens, prefill_chunk)  # the chunks the runtime prefills in
    prefill = head(2, 1)
    for start, end in zip(edges[:-1], edges[1:], strict=True):
        prefill = prefill + chunk(end - start, start)
    return {"encode_image": vision,
            "prefill": prefill,
            "refine": chunk(N_REFINE, prompt_tokens) + head(N_REFINE, 0),
            "decode_step": chunk(1, prompt_tokens) + head(1, 1)}


def floor_ms(work: Work, roof: Roofline, quantized: bool, engine: str = "onnxruntime") -> float:
    """The phase's floor in ms, its graph run by `engine` (module docstring)."""
    float_tops, int8_tops = roof.gemm_tops(engine)
    linear_rate = (int8_tops if quantized else float_tops) * 1e12
    compute_s = work.linear_flops / linear_rate + work.attn_flops / (float_tops * 1e12)
    return 1e3 * max(compute_s, work.bytes / (roof.memory_gb_s * 1e9))


def floors(work: dict[str, Work], roof: Roofline, quantized: bool, vision_engine: str = "onnxruntime") -> dict[str, float]:
    """phase -> floor ms for the phases a frame profiles, from phase_work's counts: encode_image, prefill, and
    refine (C2F) or answer and drive (MLP heads); action is the refinement's, or the answer's and the drive's
    (interpolation and token decoding are numpy, far below them); total is their sum. quantized: the bundle's
    recipe is not float32; vision_engine: what runs the vision graph (the decoder graphs always run on onnxruntime)."""
    out = {k: floor_ms(w, roof, quantized, vision_engine if k == "encode_image" else "onnxruntime") for k, w in work.items()}
    out["action"] = out["refine"] if "refine" in out else out["answer"] + out["drive"]
    out["total"] = out["encode_image"] + out["prefill"] + out["action"]
    return out
