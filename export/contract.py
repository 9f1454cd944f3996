"""The ONNX contract: every graph's inputs and outputs, their dtypes and dynamic axes, in one table.

Export writes this table into bundle.json; the runtime reads it from there (it never imports export);
tests/export/test_bundle.py checks every exported file against it. Each graph is one torch function in
export/graphs.py whose arguments and results are these, in this order.

Dimensions are ints (fixed) or names (dynamic):
    tiles         image tiles in the call               image_tokens  tiles * tokens_per_tile, or 0
    seq           new tokens in a prefill chunk (>= 2)  past          cached tokens (may be 0)
    total         past + seq (past + 30, past + 1)
Batch is 1: a vehicle plans one frame at a time.
"""

from __future__ import annotations

from .config import LinkVLAConfig

GRAPH_NAMES = ("vision", "prefill", "refine", "decode")


def _io(name: str, dtype: str, shape: list) -> dict:
    return {"name": name, "dtype": dtype, "shape": shape}


def kv_names(layers: int, kind: str) -> list[str]:
    """past / present cache names in graph order: key.0, value.0, key.1, value.1, ..."""
    return [f"{kind}_{kv}.{i}" for i in range(layers) for kv in ("key", "value")]


def graph_table(cfg: LinkVLAConfig) -> dict[str, dict[str, list[dict]]]:
    lc, side = cfg.language, cfg.vision.image_size
    k_action = len(cfg.action.codebook())
    vocab = lc.text_vocab + k_action + 2
    n = cfg.n_actions

    def cache(kind: str, length: str) -> list[dict]:
        return [_io(name, "float32", [1, lc.kv_heads, length, lc.head_dim]) for name in kv_names(lc.layers, kind)]

    return {
        "vision": {
            "inputs": [_io("pixel_values", "float32", ["tiles", 3, side, side])],
            "outputs": [_io("image_embeds", "float32", ["image_tokens", lc.hidden])],
        },
        "prefill": {
            "inputs": [
                _io("input_ids", "int64", [1, "seq"]),
                _io("image_embeds", "float32", ["image_tokens", lc.hidden]),
                _io("image_positions", "int64", ["image_tokens"]),
                _io("position_ids", "int64", [1, "seq"]),
                *cache("past", "past"),
            ],
            "outputs": [
                _io("goal_logits", "float32", [1, 2, k_action]),  # action logits at the last two positions
                _io("last_logits", "float32", [1, vocab]),  # unified logits at the last position
                *cache("present", "total"),
            ],
        },
        "refine": {
            "inputs": [
                _io("coarse_tokens", "int64", [1, n]),  # codebook indices, path then speed
                _io("position_ids", "int64", [1, n]),
                *cache("past", "past"),
            ],
            "outputs": [
                _io("refined_tokens", "int64", [1, n]),  # codebook indices (argmax inside the graph)
                _io("action_logits", "float32", [1, n, k_action]),
            ],
        },
        "decode": {
            "inputs": [
                _io("input_ids", "int64", [1, 1]),
                _io("position_ids", "int64", [1, 1]),
                *cache("past", "past"),
            ],
            "outputs": [
                _io("logits", "float32", [1, vocab]),
                *cache("present", "total"),
            ],
        },
    }
