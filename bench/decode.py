"""A decode step against the length of the cache it reads: its floor, and what costs per cached token.

    linkvla-bench decode [BUNDLE] [--cache 1 548 1100 2200] [--runs 20] [--steps 4]

Default bundle: the cached internvl2-1b int8. For each cache length P, Phases.decode_step on a cache of random
keys and values (a step's time does not depend on them): --steps steps a length in each of --runs rounds, after
one warm-up round, the lengths (and the GEMV chain below) interleaved in every round so that a drifting machine
slows them alike. Each length's median is held against its floor: profiling/floors.py's decode_step work at this
CPU's roofline, measured in this process before and after the rounds, their mean (floors.bracket; the report keeps
their spread).
Then:
  fit      ms = weights part + P x per-token part, least squares over the lengths, beside the floor's same two
           parts: the step's weights and the cache's bytes a token, each at the measured bandwidth
  growth   onnxruntime's own profiler over five steps at the shortest and at the longest cache: the operator types
           whose median kernel time grows most between the two, which is where a cached token's cost goes
  GEMVs    the step's weight products alone: one row through a chain of MatMuls of the decoder's weight shapes
           (each layer's q, k, v, o, gate, up and down, then the unified head), random weights quantized as the
           bundle's recipe quantizes them (export/quantize.py), with no other operator between them; what the
           weights part would be if the graph were its GEMVs and nothing else
Commentary, the AR plan and --explain run one such step a token, on a cache that grows by one each step.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnxruntime as ort
from linkvla.core import contract as C
from linkvla.profiling import roofline as rl
from linkvla.profiling.floors import bracket, floor_ms, phase_work
from linkvla.profiling.report import Table
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.phases import Phases, decoder_feeds, session_options

from .common import BenchError, kernel_ms, profiled_session, progress

NAME = "decode"
HELP = "a decode step against its cache's length: floor, fit and the operators that grow with the cache"
RUNS = 20
GROWTH_SHOWN = 5
PROFILED = 5  # profiled steps a cache length: one step's operator times move by a millisecond
TOKEN = 5  # any id: the step's work does not depend on it


def _random_cache(ph: Phases, p: int, rng: np.random.Generator) -> tuple[list[np.ndarray], list[ort.OrtValue]]:
    """A cache of p tokens -> (the arrays, which must outlive the OrtValues over them; the OrtValues)."""
    arrays = [rng.standard_normal((1, ph.kv_heads, p, ph.head_dim)).astype(np.float32) for _ in ph.past_names]
    return arrays, [ort.OrtValue.ortvalue_from_numpy(a) for a in arrays]


def time_steps(ph: Phases, lengths: list[int], rounds: int, steps: int,
               chain: Callable[[], object] | None = None) -> tuple[dict[int, float], float | None]:
    """(cache length -> median ms of a decode step on it, median ms of `chain`, timed in the same rounds)."""
    rng = np.random.default_rng(0)
    caches = {p: _random_cache(ph, p, rng) for p in lengths}
    runs: dict[int | str, Callable[[], object]] = {
        p: (lambda p=p: ph.decode_step(TOKEN, p, caches[p][1])) for p in lengths}  # always the same cache
    if chain is not None:
        runs["chain"] = chain
    times: dict[int | str, list[float]] = {k: [] for k in runs}
    for i in progress(range(rounds + 1), "decode"):
        for k, fn in runs.items():
            fn()  # untimed: a session's first run after another's measured up to 20x slower (tiny chain)
            for _ in range(steps):
                t0 = time.perf_counter()
                fn()
                if i:
                    times[k].append((time.perf_counter() - t0) * 1e3)
    med = {k: statistics.median(v) for k, v in times.items()}
    return {p: med[p] for p in lengths}, med.get("chain")


def growth(bundle: Bundle, threads: int, short: int, long: int) -> dict[str, dict[str, float]]:
    """Operator type -> kernel ms of a decode step at the short and the long cache (onnxruntime's profiler, the
    decoder graph as onnxruntime optimised it; per operator, the median of PROFILED steps), largest growth first."""
    io = {i["name"]: i for i in bundle.graph_io(C.DECODER)["inputs"]}
    pasts = [n for n in io if n.startswith(C.PAST + "_")]
    width = io[C.IMAGE_EMBEDS]["shape"][1]
    rng = np.random.default_rng(0)
    by = {}
    with tempfile.TemporaryDirectory() as tmp:
        for p in (short, long):
            s = profiled_session(bundle.graph_file(C.DECODER), threads, Path(tmp) / f"decode{p}")
            feeds = {**decoder_feeds(np.array([TOKEN]), np.array([p]), block=False, width=width, action_rows=[], text_rows=[0]),
                     **{n: rng.standard_normal((1, io[n]["shape"][1], p, io[n]["shape"][3])).astype(np.float32) for n in pasts}}
            for _ in range(2 + PROFILED):  # two warm-ups, then the profiled steps
                s.run(None, feeds)
            trace = json.loads(Path(s.end_profiling()).read_text())
            steps = [kernel_ms(trace, 2 + i) for i in range(PROFILED)]
            by[p] = {op: statistics.median(step.get(op, 0.0) for step in steps) for op in set().union(*steps)}
    ms = {op: {"short_ms": round(by[short].get(op, 0.0), 3), "long_ms": round(by[long].get(op, 0.0), 3)}
          for op in set(by[short]) | set(by[long])}
    return dict(sorted(ms.items(), key=lambda kv: kv[1]["short_ms"] - kv[1]["long_ms"]))


def write_gemv_chain(path: Path, manifest: dict) -> None:
    """The decode step's weight products as one chain of MatMuls on a (1, A) row (module docstring), float32
    weights from seed 0, saved beside `path` as external data."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    lang = manifest["model"]["language"]
    a, f, layers = lang["hidden"], lang["intermediate"], lang["layers"]
    kv = a // lang["heads"] * lang["kv_heads"]
    rng = np.random.default_rng(0)
    inits, nodes, outputs = [], [], []

    def matmul(x: str, name: str, k: int, n: int) -> str:
        inits.append(numpy_helper.from_array(rng.standard_normal((k, n), dtype=np.float32) * 0.02, name))
        nodes.append(helper.make_node("MatMul", [x, name], [name + ".y"]))
        return name + ".y"

    x = "x"
    for i in range(layers):
        q = matmul(x, f"l{i}.q", a, a)
        outputs += [matmul(q, f"l{i}.k", a, kv), matmul(q, f"l{i}.v", a, kv)]
        o = matmul(q, f"l{i}.o", a, a)
        nodes.append(helper.make_node("Add", [matmul(o, f"l{i}.gate", a, f), matmul(o, f"l{i}.up", a, f)], [f"l{i}.h"]))
        x = matmul(f"l{i}.h", f"l{i}.down", f, a)
    outputs.append(matmul(x, "head", a, manifest["layout"]["vocab_size"]))
    graph = helper.make_graph(nodes, "gemv_chain", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, a])],
                              [helper.make_tensor_value_info(o, TensorProto.FLOAT, None) for o in outputs], inits)
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), str(path),
              save_as_external_data=True, location=path.name + ".data")


def gemv_chain(manifest: dict, threads: int, work: Path) -> Callable[[], object] | None:
    """One run of the GEMV chain (write_gemv_chain) at the bundle's recipe, its files under `work`; None for int4,
    whose layers the chain would have to quantize to 4 bits and its heads to 8, which it does not."""
    recipe = manifest["quantization"]["recipe"]
    if recipe == "int4":
        return None
    from linkvla.export.quantize import int8

    path = work / "chain.onnx"
    write_gemv_chain(path, manifest)
    if recipe == "int8":
        int8(path, work / "chain.int8.onnx")
        path = work / "chain.int8.onnx"
    s = ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(1).standard_normal((1, manifest["model"]["language"]["hidden"])).astype(np.float32)
    return lambda: s.run(None, {"x": x})


def _sig(x: float) -> float:
    """x to 4 significant digits: a tiny model's step is hundredths of a millisecond."""
    return float(f"{x:.4g}")


def _fit(lengths: list[int], ms: list[float]) -> tuple[float, float]:
    """Least squares ms = a + b P -> (a, b)."""
    b, a = np.polyfit(np.asarray(lengths, float), np.asarray(ms, float), 1)
    return float(a), float(b)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bundle", nargs="?", type=Path, help="a bundle (default: the cached internvl2-1b int8)")
    p.add_argument("--cache", type=int, nargs="+", default=[1, 548, 1100, 2200],
                   help="cache lengths, in tokens (default 1 548 1100 2200: none, the golden prompt, 2x and 4x it)")
    p.add_argument("--steps", type=int, default=4, help="steps a length a round (default 4)")


def run(args: argparse.Namespace) -> dict:
    lengths = sorted(set(args.cache))
    if len(lengths) < 2 or lengths[0] < 1:
        raise BenchError(f"--cache needs at least two different lengths of 1 token or more, got {args.cache}")
    if args.bundle is None:
        from linkvla.export.cache_export import ensure_default_bundle

        args.bundle = ensure_default_bundle("int8", "internvl2-1b")
    bundle = Bundle.open(args.bundle, verify=False)
    if C.DECODER not in bundle.manifest["graphs"]:
        raise BenchError(f"{args.bundle} has no {C.DECODER} graph (an older linkvla-export); export it again")
    before = rl.measure(args.threads)
    ph = Phases(bundle, threads=args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        ms, chain = time_steps(ph, lengths, args.runs, args.steps, gemv_chain(bundle.manifest, args.threads, Path(tmp)))
    after = rl.measure(args.threads)
    roof, spread = bracket(before, after)
    quantized = bundle.manifest["quantization"]["recipe"] != "float32"
    floors = {p: floor_ms(phase_work(bundle.manifest, p)["decode_step"], roof, quantized) for p in lengths}
    (a, b), (fa, fb) = _fit(lengths, [ms[p] for p in lengths]), _fit(lengths, [floors[p] for p in lengths])
    return {"bundle": str(args.bundle), "memory_gb_s": round(roof.memory_gb_s, 1), "roofline_spread": round(spread, 3),
            "roofline_probes": [{k: v for k, v in vars(r).items() if v is not None} for r in (before, after)],
            "steps": {str(p): {"ms": _sig(ms[p]), "floor_ms": _sig(floors[p]), "vs_floor": round(_sig(ms[p]) / _sig(floors[p]), 2)}
                      for p in lengths},
            "fit": {"weights_ms": _sig(a), "floor_weights_ms": _sig(fa),
                    "per_1000_tokens_ms": _sig(1e3 * b), "floor_per_1000_tokens_ms": _sig(1e3 * fb)},
            "gemv_chain_ms": None if chain is None else _sig(chain),
            "growth": growth(bundle, args.threads, lengths[0], lengths[-1])}


def table(results: dict) -> Table:
    rows = [(f"decode step on a {int(p):,}-token cache", r["ms"], r["floor_ms"], f"{r['vs_floor']:.2f}x")
            for p, r in results["steps"].items()]
    f = results["fit"]
    rows.append(("fit: the weights part (no cache)", f["weights_ms"], f["floor_weights_ms"], f"{f['weights_ms'] / f['floor_weights_ms']:.2f}x"))
    if results["gemv_chain_ms"] is not None:
        rows.append(("the weights part's GEMVs alone, as a bare chain", results["gemv_chain_ms"], f["floor_weights_ms"],
                     f"{results['gemv_chain_ms'] / f['floor_weights_ms']:.2f}x"))
    rows.append(("fit: per 1,000 cached tokens", f["per_1000_tokens_ms"], f["floor_per_1000_tokens_ms"],
                 f"{f['per_1000_tokens_ms'] / f['floor_per_1000_tokens_ms']:.1f}x"))
    lengths = list(results["steps"])
    for op, g in list(results["growth"].items())[:GROWTH_SHOWN]:
        rows.append((f"grows with the cache: {op}, {int(lengths[0]):,} -> {int(lengths[-1]):,} tokens (profiled)",
                     g["long_ms"], "", f"{g['long_ms'] - g['short_ms']:+.3f} ms"))
    rows.append(("the roofline's probes before and after the rounds, apart", f"{results['roofline_spread']:.0%}", "", ""))
    return Table(("measure", "ms", "floor, ms", "ms / floor"), tuple(rows))
