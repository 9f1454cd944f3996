"""The ONNX contract: every graph's inputs and outputs, their dtypes and dynamic axes, in one table.

Export writes this table into bundle.json; the runtime reads it from there and binds every input and
output by the names defined here; tests/export/test_bundle.py checks every exported file against it.
Each graph is one torch function in export/graphs.py whose arguments and results are these, in this order.

Dimensions are ints (fixed) or names (dynamic):
    tiles         image tiles in the call               image_tokens  tiles * tokens_per_tile, or 0
    seq           new tokens in a chunk (prefill >= 2,  past          cached tokens (may be 0)
                  decoder >= 1)
    total         past + seq (past + 30, past + 1)      action_rows / text_rows   rows the decoder returns logits for
Batch is 1: a vehicle plans one frame at a time.

Two action heads (bundle.json "head"), each with its graphs:
    action_tokens  LinkVLA: trajectories as codebook tokens, decoded C2F or AR (graph_table)
    mlp            SimLingo: 20 route and 10 speed queries after the answer, read out by MLP heads
                   (mlp_graph_table); vision as LinkVLA's, one decoder graph for the prompt and the answer's
                   decode steps, with the two target points' embeddings spliced in, and the driving block
"""

from __future__ import annotations

from dataclasses import dataclass

from .vocab import TokenLayout

# graph names
VISION, PREFILL, REFINE, DECODE, DECODER = "vision", "prefill", "refine", "decode", "decoder"
GRAPH_NAMES = (VISION, PREFILL, REFINE, DECODE, DECODER)  # each exported from its torch function

# input and output names
PIXEL_VALUES = "pixel_values"
IMAGE_EMBEDS = "image_embeds"
INPUT_IDS = "input_ids"
IMAGE_POSITIONS = "image_positions"
POSITION_IDS = "position_ids"
COARSE_TOKENS = "coarse_tokens"
GOAL_LOGITS = "goal_logits"
LAST_LOGITS = "last_logits"
REFINED_TOKENS = "refined_tokens"
ACTION_LOGITS = "action_logits"
LOGITS = "logits"
BLOCK = "block"
ACTION_ROWS = "action_rows"
TEXT_ROWS = "text_rows"
TEXT_LOGITS = "text_logits"
PAST, PRESENT = "past", "present"  # cache name prefixes: past_key.0, present_value.3, ...

# the MLP head's graphs and the names only they use
LANGUAGE, DRIVING = "language", "driving"
TARGET_POINTS = "target_points"
TARGET_POSITIONS = "target_positions"
PATH = "path"
SPEED_WAYPOINTS = "speed_waypoints"

ACTION_TOKENS, MLP = "action_tokens", "mlp"  # bundle.json "head"
HEAD_GRAPHS = {ACTION_TOKENS: GRAPH_NAMES, MLP: (VISION, LANGUAGE, DRIVING)}


@dataclass(frozen=True)
class GraphDims:
    """The model dimensions the table depends on (export derives them from its LinkVLAConfig)."""

    tile_size: int  # S, pixels per tile side
    hidden: int  # A, decoder width (also the width of the projected image rows)
    layers: int  # decoder layers
    kv_heads: int  # Hkv
    head_dim: int  # hd
    layout: TokenLayout  # V = layout.vocab_size, K = layout.n_action
    n_actions: int  # n = n_path + n_speed


def _io(name: str, dtype: str, shape: list) -> dict:
    return {"name": name, "dtype": dtype, "shape": shape}


def kv_names(layers: int, kind: str) -> list[str]:
    """past / present cache names in graph order: key.0, value.0, key.1, value.1, ..."""
    return [f"{kind}_{kv}.{i}" for i in range(layers) for kv in ("key", "value")]


def is_cache(name: str) -> bool:
    return name.startswith((PAST + "_", PRESENT + "_"))


def graph_table(d: GraphDims) -> dict[str, dict[str, list[dict]]]:
    k_action, vocab, n = d.layout.n_action, d.layout.vocab_size, d.n_actions

    def cache(kind: str, length: str) -> list[dict]:
        return [_io(name, "float32", [1, d.kv_heads, length, d.head_dim]) for name in kv_names(d.layers, kind)]

    vision = {
        "inputs": [_io(PIXEL_VALUES, "float32", ["tiles", 3, d.tile_size, d.tile_size])],
        "outputs": [_io(IMAGE_EMBEDS, "float32", ["image_tokens", d.hidden])],
    }
    return {
        VISION: vision,
        PREFILL: {
            "inputs": [
                _io(INPUT_IDS, "int64", [1, "seq"]),
                _io(IMAGE_EMBEDS, "float32", ["image_tokens", d.hidden]),
                _io(IMAGE_POSITIONS, "int64", ["image_tokens"]),
                _io(POSITION_IDS, "int64", [1, "seq"]),
                *cache(PAST, "past"),
            ],
            "outputs": [
                _io(GOAL_LOGITS, "float32", [1, 2, k_action]),  # action logits at the last two positions
                _io(LAST_LOGITS, "float32", [1, vocab]),  # unified logits at the last position
                *cache(PRESENT, "total"),
            ],
        },
        REFINE: {
            "inputs": [
                _io(COARSE_TOKENS, "int64", [1, n]),  # codebook indices, path then speed
                _io(POSITION_IDS, "int64", [1, n]),
                *cache(PAST, "past"),
            ],
            "outputs": [
                _io(REFINED_TOKENS, "int64", [1, n]),  # codebook indices (argmax inside the graph)
                _io(ACTION_LOGITS, "float32", [1, n, k_action]),
            ],
        },
        DECODE: {
            "inputs": [
                _io(INPUT_IDS, "int64", [1, 1]),
                _io(POSITION_IDS, "int64", [1, 1]),
                *cache(PAST, "past"),
            ],
            "outputs": [
                _io(LOGITS, "float32", [1, vocab]),
                *cache(PRESENT, "total"),
            ],
        },
        DECODER: {
            "inputs": [
                _io(INPUT_IDS, "int64", [1, "seq"]),
                _io(IMAGE_EMBEDS, "float32", ["image_tokens", d.hidden]),
                _io(IMAGE_POSITIONS, "int64", ["image_tokens"]),
                _io(POSITION_IDS, "int64", [1, "seq"]),
                _io(BLOCK, "int64", [1]),  # 0: causal; 1: the new tokens see each other and the cache (C2F refinement)
                _io(ACTION_ROWS, "int64", ["action_rows"]),  # rows of the chunk to return action logits for
                _io(TEXT_ROWS, "int64", ["text_rows"]),  # rows of the chunk to return unified logits for
                *cache(PAST, "past"),
            ],
            "outputs": [
                _io(ACTION_LOGITS, "float32", [1, "action_rows", k_action]),
                _io(TEXT_LOGITS, "float32", [1, "text_rows", vocab]),
                *cache(PRESENT, "total"),
            ],
        },
    }


@dataclass(frozen=True)
class MlpDims:
    """What the MLP head's table depends on (export derives them from its SimLingoConfig)."""

    tile_size: int  # S
    hidden: int  # A
    layers: int
    kv_heads: int  # Hkv
    head_dim: int  # hd
    vocab: int  # V, rows of the text head
    n_path: int  # route queries (20)
    n_speed: int  # speed queries (10)


def mlp_graph_table(d: MlpDims) -> dict[str, dict[str, list[dict]]]:
    def cache(kind: str, length: str) -> list[dict]:
        return [_io(name, "float32", [1, d.kv_heads, length, d.head_dim]) for name in kv_names(d.layers, kind)]

    n = d.n_path + d.n_speed
    return {
        VISION: {
            "inputs": [_io(PIXEL_VALUES, "float32", ["tiles", 3, d.tile_size, d.tile_size])],
            "outputs": [_io(IMAGE_EMBEDS, "float32", ["image_tokens", d.hidden])],
        },
        LANGUAGE: {  # the prompt (image rows and target points spliced in), then one answer token a call
            "inputs": [
                _io(INPUT_IDS, "int64", [1, "seq"]),
                _io(IMAGE_EMBEDS, "float32", ["image_tokens", d.hidden]),
                _io(IMAGE_POSITIONS, "int64", ["image_tokens"]),
                _io(TARGET_POINTS, "float32", ["targets", 2]),  # metres, ego frame; 0 rows after the prompt
                _io(TARGET_POSITIONS, "int64", ["targets"]),
                _io(POSITION_IDS, "int64", [1, "seq"]),
                *cache(PAST, "past"),
            ],
            "outputs": [
                _io(LAST_LOGITS, "float32", [1, d.vocab]),  # text logits at the last position
                *cache(PRESENT, "total"),
            ],
        },
        DRIVING: {  # the n queries after the prompt and the answer, causal as SimLingo's one forward pass
            "inputs": [_io(POSITION_IDS, "int64", [1, n]), *cache(PAST, "past")],
            "outputs": [
                _io(PATH, "float32", [1, d.n_path, 2]),  # metres, ego frame, cumulative sums of the route head
                _io(SPEED_WAYPOINTS, "float32", [1, d.n_speed, 2]),
            ],
        },
    }
