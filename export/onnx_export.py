"""torch -> ONNX for each graph of export/graphs.py, shapes and names from linkvla.core.contract.

Uses torch.onnx.export with the dynamo exporter (torch.export, then onnxscript's optimizer). Dynamic
dimensions get the contract's names in the saved file, so a reader of the graph sees `past`, not `s23`.
"""

from __future__ import annotations

import contextlib
import gc
import io
import warnings
from pathlib import Path

import onnx
import torch
from linkvla.core.contract import graph_table

from .graphs import GRAPH_MODULES
from .model import LinkVLA

EXAMPLE_PAST = 4  # cached tokens in the example inputs; any value > 1 keeps the dimension symbolic
EXAMPLE_SEQ = 8
EXAMPLE_IMAGE_TOKENS = 3


def _example(model: LinkVLA, name: str) -> tuple[tuple, tuple]:
    """Example arguments and torch.export dynamic-shape specs for one graph, in table order."""
    cfg, lc = model.cfg, model.cfg.language
    dims = {
        "tiles": torch.export.Dim("tiles", min=1, max=64),
        "seq": torch.export.Dim("seq", min=2, max=32768),  # exported at >= 2; the decoder graph also runs at 1
        "action_rows": torch.export.Dim("action_rows", min=0, max=32768),
        "text_rows": torch.export.Dim("text_rows", min=0, max=32768),
        "past": torch.export.Dim("past", min=0, max=32768),
        "image_tokens": torch.export.Dim("image_tokens", min=0, max=32768),
    }
    gen = torch.Generator().manual_seed(0)
    past = tuple(torch.randn(1, lc.kv_heads, EXAMPLE_PAST, lc.head_dim, generator=gen) for _ in range(2 * lc.layers))
    past_spec = tuple({2: dims["past"]} for _ in past)
    n = cfg.n_actions
    if name == "vision":
        side = cfg.vision.image_size
        return (torch.randn(2, 3, side, side, generator=gen),), ({0: dims["tiles"]},)
    if name == "prefill":
        t, m = EXAMPLE_SEQ, EXAMPLE_IMAGE_TOKENS
        args = (torch.randint(0, lc.text_vocab, (1, t), generator=gen), torch.randn(m, lc.hidden, generator=gen),
                torch.arange(1, 1 + m), torch.arange(EXAMPLE_PAST, EXAMPLE_PAST + t)[None], *past)
        spec = ({1: dims["seq"]}, {0: dims["image_tokens"]}, {0: dims["image_tokens"]}, {1: dims["seq"]}, past_spec)
        return args, spec
    if name == "refine":
        args = (torch.randint(0, model.layout.n_action, (1, n), generator=gen),
                torch.arange(EXAMPLE_PAST, EXAMPLE_PAST + n)[None], *past)
        return args, (None, None, past_spec)
    if name == "decoder":
        t, m = EXAMPLE_SEQ, EXAMPLE_IMAGE_TOKENS
        args = (torch.randint(0, lc.text_vocab, (1, t), generator=gen), torch.randn(m, lc.hidden, generator=gen),
                torch.arange(1, 1 + m), torch.arange(EXAMPLE_PAST, EXAMPLE_PAST + t)[None], torch.tensor([0]),
                torch.tensor([t - 3, t - 2, t - 1]), torch.tensor([t - 2, t - 1]), *past)
        spec = ({1: dims["seq"]}, {0: dims["image_tokens"]}, {0: dims["image_tokens"]}, {1: dims["seq"]}, None,
                {0: dims["action_rows"]}, {0: dims["text_rows"]}, past_spec)
        return args, spec
    if name == "decode":
        args = (torch.randint(0, model.layout.vocab_size, (1, 1), generator=gen), torch.tensor([[EXAMPLE_PAST]]), *past)
        return args, (None, None, past_spec)
    raise ValueError(f"unknown graph {name!r}")


def _name_dims(proto: onnx.ModelProto, table: dict) -> None:
    """Write the contract's dimension names (and fixed sizes) onto the graph's inputs and outputs."""
    for values, entries in ((proto.graph.input, table["inputs"]), (proto.graph.output, table["outputs"])):
        by_name = {v.name: v for v in values}
        for entry in entries:
            dims = by_name[entry["name"]].type.tensor_type.shape.dim
            assert len(dims) == len(entry["shape"]), f"{entry['name']}: rank {len(dims)}, contract {entry['shape']}"
            for d, want in zip(dims, entry["shape"], strict=True):
                if isinstance(want, str):
                    d.dim_param = want
                else:
                    d.dim_value = want


def export_graph(model: LinkVLA, name: str, path: Path, opset: int = 18) -> Path:
    """Export one of LinkVLA's graphs to `path` with its weights in `path.name + '.data'` beside it."""
    args, spec = _example(model, name)
    return export_module(GRAPH_MODULES[name](model).eval(), args, spec, graph_table(model.cfg.graph_dims())[name],
                         path, opset)


def export_module(module: torch.nn.Module, args: tuple, spec: tuple, table: dict, path: Path, opset: int = 18) -> Path:
    """Export a graph's torch function, its inputs and outputs named and shaped as its contract `table` entry."""
    quiet = io.StringIO()
    with torch.no_grad(), warnings.catch_warnings(), contextlib.redirect_stdout(quiet):
        # torch.export prints progress and warns about axis renames we undo below; keep the CLI's output clean
        warnings.simplefilter("ignore")
        program = torch.onnx.export(
            module, args, dynamo=True, opset_version=opset, optimize=True, verbose=False,
            input_names=[io_["name"] for io_ in table["inputs"]],
            output_names=[io_["name"] for io_ in table["outputs"]],
            dynamic_shapes=spec,
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    program.save(str(path), external_data=True)
    del program  # it holds folded copies of the weights (GBs at real size)
    gc.collect()
    proto = onnx.load(str(path), load_external_data=False)
    _name_dims(proto, table)
    onnx.save(proto, str(path))
    return path
