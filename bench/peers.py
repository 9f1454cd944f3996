"""The real-size frame against its peers on the same weights, in one run: onnxruntime CPU, OpenVINO CPU, ours.

    linkvla-bench peers [BUNDLE] [--runs 5]    # default: the cached internvl2-1b int8 bundle

Rows (2 pinned cores, 2 threads everywhere, median of --runs after a warm-up, one tile a run as the runtime
runs them; the vision rows interleaved round by round, so that a drifting machine slows them alike):
  vision, 2 tiles   the peers on the bundle's source weights, its float32 vision graph exported afresh:
                    onnxruntime float32 and dynamic int8 (bundle version 2's recipe); OpenVINO bf16, bf16 with
                    nncf's int8 weight compression, nncf's default static int8 (transformer preset, the same
                    calibration tiles); and the bundle's own static-int8 vision graph on both engines (ours)
  prefill / refine / decode step
                    onnxruntime on the split prefill / refine / decode graphs (one session each) and on the
                    decoder graph (one session for all three, what the runtime runs), the prompt in one call;
                    the runtime's default, the decoder graph with the prompt in causal chunks; OpenVINO's
                    recipes on the same decoder graph exported afresh (bench/openvino_decoder.py); with
                    --genai, onnxruntime-genai's builder models under genai's own runtime
                    (bench/genai_native.py, run by --genai-python)
  whole frame       Engine.plan, C2F, vision on onnxruntime and on OpenVINO; peak RSS of each in a fresh process
  where the time goes onnxruntime's own profiler over one vision run, one prefill and one decode step, per operator type
Needs the export and openvino extras. Its table is the comparison's rows: ours, the best peer, their ratio.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
from linkvla.core import contract as C
from linkvla.profiling.profile_run import peak_rss_mb
from linkvla.profiling.report import Table
from linkvla.profiling.roofline import median_ms
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.openvino_vision import OpenVinoVision, compile_cpu
from linkvla.runtime.phases import DEFAULT_PREFILL_CHUNK, Phases, session_options

from .common import BenchError, kernel_ms, profiled_session, progress
from .genai import native_rows

NAME = "peers"
HELP = "the real-size frame against onnxruntime, OpenVINO and onnxruntime-genai recipes on the same weights"
RUNS = 5
FRAME = {"speed": 6.0, "target": (30.0, -2.0), "instruction": "go faster"}


def source_model(bundle: Bundle):
    """The PyTorch model the bundle was exported from: the peers run on the same weights."""
    from linkvla.export.checkpoint import import_internvl, load_checkpoint
    from linkvla.export.config import preset
    from linkvla.export.default_model import default_model, default_source
    from linkvla.export.model import LinkVLA, init_weights

    source = bundle.manifest["source"]
    if source.get("kind") == "random":
        return init_weights(LinkVLA(preset(source["preset"])), seed=source["seed"]).eval()
    if source.get("kind") == "checkpoint":
        return load_checkpoint(source["path"])
    if source.get("kind") == "internvl":  # a published checkpoint directory, with the LoRA it was exported with
        return import_internvl(source["path"], lora=source.get("lora", {}).get("path")).model
    if source == default_source():
        return default_model()[0]
    raise BenchError(f"the bundle's source {source} cannot be rebuilt here")


def _openvino(model, threads: int):
    request = compile_cpu(model, threads)[0].create_infer_request()
    return lambda x: request.infer({C.PIXEL_VALUES: x})[0].copy()


def _onnxruntime(path: Path, threads: int):
    session = ort.InferenceSession(str(path), session_options(threads), providers=["CPUExecutionProvider"])
    return lambda x: session.run(None, {C.PIXEL_VALUES: x})[0]


def vision_peers(bundle: Bundle, model, threads: int, work: Path) -> dict:
    """name -> one-tile function, every peer recipe on the source weights (`model`) and the bundle's own graph."""
    import nncf
    import openvino as ov
    from linkvla.export.bundle import calibration_tiles
    from linkvla.export.onnx_export import export_graph
    from linkvla.export.quantize import int8, optimize

    cfg = model.cfg
    raw = export_graph(model, C.VISION, work / "vision.onnx")
    fused = work / "vision.fused.onnx"
    optimize(raw, fused, C.VISION, cfg.vision.heads, cfg.vision.hidden)
    int8(fused, work / "vision.int8.onnx")
    core = ov.Core()
    tiles = calibration_tiles(cfg)
    static = nncf.quantize(core.read_model(str(raw)), nncf.Dataset([{C.PIXEL_VALUES: t[None]} for t in tiles]),
                           model_type=nncf.ModelType.TRANSFORMER, subset_size=len(tiles))
    ours = OpenVinoVision(bundle, threads)
    precision = ours.precision
    return {
        "onnxruntime float32": _onnxruntime(fused, threads),
        "onnxruntime dynamic int8 (bundle v2 recipe)": _onnxruntime(work / "vision.int8.onnx", threads),
        f"openvino {precision} (float32 graph)": _openvino(core.read_model(str(fused)), threads),
        f"openvino {precision} + nncf int8 weight compression": _openvino(nncf.compress_weights(core.read_model(str(fused))),
                                                                       threads),
        f"openvino nncf static int8, default transformer preset ({precision} elsewhere)": _openvino(static, threads),
        "ours: onnxruntime, bundle's static int8": _onnxruntime(bundle.graph_file(C.VISION), threads),
        f"ours: openvino {ours.precision}, bundle's static int8": ours,
    }


def vision_rows(bundle: Bundle, runs: int, threads: int) -> dict:
    """2 tiles, one a run, each peer once a round; correlation of its image embeddings with onnxruntime float32
    on a held-out frame (a golden scene, not one the calibration saw)."""
    from linkvla.export.bundle import frame_tiles
    from linkvla.sim.seeds import golden_scenes

    model = source_model(bundle)
    tiles = [t[None] for t in frame_tiles(model.cfg, golden_scenes(("none",))[0])]
    with tempfile.TemporaryDirectory() as tmp:
        peers = vision_peers(bundle, model, threads, Path(tmp))
        del model
        outputs = {name: np.concatenate([f(t) for t in tiles]) for name, f in peers.items()}  # also the warm-up
        ref = outputs["onnxruntime float32"].ravel()
        times = {name: [] for name in peers}
        for _ in progress(range(runs), "peers: vision rounds"):
            for name, f in peers.items():
                t0 = time.perf_counter()
                for t in tiles:
                    f(t)
                times[name].append((time.perf_counter() - t0) * 1e3)
    ours = min((n for n in times if n.startswith("ours")), key=lambda n: statistics.median(times[n]))
    best_peer = min((n for n in times if n.startswith("openvino")), key=lambda n: statistics.median(times[n]))
    rows = {name: {"ms": round(statistics.median(t)), "r_vs_float32": round(float(np.corrcoef(outputs[name].ravel(), ref)[0, 1]), 6)}
            for name, t in times.items()}
    return {"rows": rows, "fastest_ours": ours, "best_openvino_peer": best_peer,
            "ours_over_best_openvino_peer": round(statistics.median(times[ours]) / statistics.median(times[best_peer]), 3)}


def _decoder_phases(bundle: Bundle, mode: str, chunk: int | None, runs: int, threads: int, ids: np.ndarray,
                    coarse: np.ndarray) -> dict:
    ph = Phases(bundle, threads=threads, decoder=mode, prefill_chunk=chunk)
    no_img = ph._no_image()
    _, _, cache = ph.prefill(ids, *no_img, 0, ph.empty_cache())
    blocks = ph.schedule.block_positions(len(ids))
    return {"prefill_ms": median_ms(lambda: ph.prefill(ids, *no_img, 0, ph.empty_cache()), runs),
            "refine_ms": median_ms(lambda: ph.refine(coarse, blocks, cache), runs),
            "decode_step_ms": median_ms(lambda: ph.decode_step(5, len(ids), cache), runs)}


OPS_SHOWN = 5  # operator types a graph's rows show; the report keeps the top 8
OURS_DECODER = f"ours: onnxruntime unified, prefill in {DEFAULT_PREFILL_CHUNK}-token chunks"


def decoder_rows(bundle: Bundle, runs: int, threads: int, prompt_tokens: int, openvino: bool) -> dict:
    rng = np.random.default_rng(0)
    ids = rng.integers(0, bundle.layout.text_vocab, prompt_tokens)
    coarse = rng.integers(0, bundle.layout.n_action, 30)
    rows = {f"onnxruntime {mode}, prefill in one call": (mode, None) for mode in ("split", "unified")}
    rows[OURS_DECODER] = ("unified", DEFAULT_PREFILL_CHUNK)
    out = {name: _decoder_phases(bundle, mode, chunk, runs, threads, ids, coarse) for name, (mode, chunk) in rows.items()}
    if openvino:
        from .openvino_decoder import decoder_peers

        with tempfile.TemporaryDirectory() as tmp:
            out.update(decoder_peers(source_model(bundle), Path(tmp), threads, ids, bundle.layout.action_ids(coarse), runs))
    return out


def genai_rows(python: str, models: list[Path], prompt_tokens: int, threads: int) -> dict:
    """onnxruntime-genai's models timed by genai's own runtime, in its own venv, as decoder rows."""
    return {f"onnxruntime-genai {name}": {"prefill_ms": r["prefill_300"], "refine_ms": r["chunk_30_on_300"],
                                          "decode_step_ms": r["decode_on_330"]}
            for name, r in native_rows(python, models, prompt_tokens, threads).items()}


def table(report: dict) -> Table:
    """The comparison's rows: ours, the best peer, their ratio (ours / peer)."""
    rows = []
    vision = report["vision_2_tiles"]
    if vision:
        best = vision["best_openvino_peer"]
        rows.append(("vision, 2 tiles", vision["rows"][vision["fastest_ours"]]["ms"], f"{best}: {vision['rows'][best]['ms']}",
                     vision["ours_over_best_openvino_peer"]))
    dec = report["decoder"]
    ours = dec[OURS_DECODER]
    for name, r in dec.items():  # every form of our decoder, then the peers' best against ours
        if not name.startswith(("openvino", "onnxruntime-genai")):
            rows += [(f"{phase[:-3]} ({report['prompt_tokens']}-token prompt): {name}", round(r[phase], 1), "", "")
                     for phase in ("prefill_ms", "refine_ms", "decode_step_ms")]
    for phase in ("prefill_ms", "refine_ms", "decode_step_ms"):
        for family in ("openvino", "onnxruntime-genai"):
            peers = {n: r[phase] for n, r in dec.items() if n.startswith(family)}
            if peers:
                best = min(peers, key=peers.get)
                rows.append((f"{phase[:-3]} ({report['prompt_tokens']}-token prompt)", round(ours[phase], 1),
                             f"{best}: {peers[best]:.1f}", round(ours[phase] / peers[best], 2)))
    for backend, frame in report["frame"].items():
        if "ms" in frame:
            rows.append((f"C2F action, vision on {backend}", frame["ms"]["action"], "", ""))
            rows.append((f"whole C2F frame, vision on {backend}", frame["ms"]["total"], "", ""))
            rows.append((f"peak RSS MB, vision on {backend}", frame["peak_rss_mb"], f"bundle {report['bundle_mb']}",
                         round(frame["peak_rss_mb"] / report["bundle_mb"], 2)))
    for graph, prof in report["op_profile"].items():  # where the time goes, onnxruntime's own profiler
        rows += [(f"where the time goes: {graph}, {op}", ms, "", f"{ms / prof['total_ms']:.0%} of {prof['total_ms']:,.0f} ms")
                 for op, ms in list(prof["top_ms"].items())[:OPS_SHOWN]]
    return Table(("measure", "ours, ms", "best peer, ms", "ours / peer"), tuple(rows))


def _by_op(trace: list[dict], run: int, top: int) -> dict:
    """Kernel milliseconds per operator type in the `run`-th model run of a session's profile -> total and top."""
    by_op = kernel_ms(trace, run)
    return {"total_ms": round(sum(by_op.values()), 1),
            "top_ms": {k: round(v, 1) for k, v in sorted(by_op.items(), key=lambda kv: -kv[1])[:top]}}


def op_profile(bundle: Bundle, threads: int, prompt_tokens: int, top: int = 8) -> dict:
    """Where the time goes inside onnxruntime: its own profiler over one vision run (2 tiles), one prefill and one
    decode step on that prefill's cache (what commentary, AR and --explain repeat per token), milliseconds summed
    per operator type (the graph as onnxruntime optimised it), the top few. Each is the second of two runs."""
    from linkvla.runtime.phases import decoder_feeds

    rng = np.random.default_rng(0)
    side = bundle.graph_io(C.VISION)["inputs"][0]["shape"][2]
    n_image = 0  # the image rows 2 tiles give, from the vision run, which comes first
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for graph in (C.VISION, C.DECODER):
            s = profiled_session(bundle.graph_file(graph), threads, Path(tmp) / graph)
            if graph == C.VISION:
                feeds = {C.PIXEL_VALUES: rng.standard_normal((2, 3, side, side)).astype(np.float32)}
                n_image = len(s.run(None, feeds)[0])
                s.run(None, feeds)
                out[graph] = _by_op(json.loads(Path(s.end_profiling()).read_text()), 1, top)
                continue
            io = {i["name"]: i for i in bundle.graph_io(graph)["inputs"]}
            pasts = [n for n in io if n.startswith(C.PAST + "_")]
            empty = {n: np.zeros((1, io[n]["shape"][1], 0, io[n]["shape"][3]), np.float32) for n in pasts}
            width = io[C.IMAGE_EMBEDS]["shape"][1]
            if prompt_tokens < n_image + 12:
                raise BenchError(f"--prompt-tokens {prompt_tokens} cannot hold the {n_image} image rows of 2 tiles "
                                 f"and the prompt's text; give at least {n_image + 12}")
            ids = rng.integers(0, bundle.layout.text_vocab, prompt_tokens)
            prompt = {**decoder_feeds(ids, np.arange(prompt_tokens), block=False, width=width,
                                      action_rows=[prompt_tokens - 2, prompt_tokens - 1], text_rows=[prompt_tokens - 1],
                                      image_embeds=rng.standard_normal((n_image, width)), image_positions=np.arange(10, 10 + n_image)),
                      **empty}
            s.run(None, prompt)  # warm-up, then the profiled prefill
            names = [o.name for o in s.get_outputs()]
            present = dict(zip(names, s.run(None, prompt), strict=True))
            step = {**decoder_feeds(np.array([5]), np.array([prompt_tokens]), block=False, width=width, action_rows=[],
                                    text_rows=[0]),
                    **{n: present[C.PRESENT + n.removeprefix(C.PAST)] for n in pasts}}
            s.run(None, step)  # warm-up, then the profiled step
            s.run(None, step)
            trace = json.loads(Path(s.end_profiling()).read_text())
            out[graph], out["decode_step"] = _by_op(trace, 1, top), _by_op(trace, 3, top)
    return out


def frame_in_fresh_process(bundle_dir: Path, backend: str, runs: int, threads: int) -> dict:
    """Engine.plan in a child process, so that each backend's peak RSS is its own."""
    code = f"""
import json, os, statistics
from linkvla.profiling.profile_run import peak_rss_mb
os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:{threads}])
from linkvla.runtime import Engine
from linkvla.sim.render import road_frame
e = Engine.load({str(bundle_dir)!r}, threads={threads}, verify=False, vision_backend={backend!r})
frame = road_frame(0.002)
plans = [e.plan(frame, **{FRAME!r}) for _ in range({runs} + 1)][1:]
med = {{k: round(statistics.median(p.timings_ms[k] for p in plans), 1) for k in plans[0].timings_ms}}
med["action"] = round(statistics.median(p.timings_ms["interpolate"] + p.timings_ms["refine"] + p.timings_ms["decode_tokens"]
                                        for p in plans), 1)
print(json.dumps({{"ms": med, "backends": e.phases.backends,
                  "peak_rss_mb": round(peak_rss_mb())}}))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if done.returncode != 0:
        return {"error": done.stderr.strip().splitlines()[-1]}
    return json.loads(done.stdout.strip().splitlines()[-1])


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bundle", nargs="?", type=Path, help="a real-size bundle (default: the cached internvl2-1b int8)")
    p.add_argument("--prompt-tokens", type=int, default=548,
                   help="prefill length (the 2-tile planning prompt in Qwen2's tokens, docs/notebook/2026-12-17-performance-log.md)")
    p.add_argument("--skip-vision", action="store_true", help="leave out the vision peers (the slowest part of the run)")
    p.add_argument("--skip-openvino-decoder", action="store_true", help="leave out OpenVINO's decoder recipes")
    p.add_argument("--genai", type=Path, action="append", default=[], metavar="GENAI_DIR",
                   help="an onnxruntime-genai builder model of the same decoder weights (repeatable; "
                        "`linkvla-bench genai --help` says how to build one)")
    p.add_argument("--genai-python", default="python3", help="the python of the venv with onnxruntime-genai")


def run(args: argparse.Namespace) -> dict:
    if args.bundle is None:
        from linkvla.export.cache_export import ensure_default_bundle

        args.bundle = ensure_default_bundle("int8", "internvl2-1b")
    bundle = Bundle.open(args.bundle, verify=False)
    if bundle.manifest["quantization"]["recipe"] == "float32":
        raise BenchError("give a quantized bundle (its static-int8 vision graph is what is compared)")
    bundle_mb = sum(e["bytes"] for e in bundle.manifest["files"].values()) / 1e6
    decoder = decoder_rows(bundle, args.runs, args.threads, args.prompt_tokens, not args.skip_openvino_decoder)
    if args.genai:
        decoder.update(genai_rows(args.genai_python, args.genai, args.prompt_tokens, args.threads))
    return {"bundle": str(args.bundle), "bundle_mb": round(bundle_mb), "prompt_tokens": args.prompt_tokens,
            "vision_2_tiles": None if args.skip_vision else vision_rows(bundle, args.runs, args.threads),
            "decoder": decoder,
            "op_profile": op_profile(bundle, args.threads, args.prompt_tokens),
            "frame": {b: frame_in_fresh_process(args.bundle, b, args.runs, args.threads) for b in ("onnxruntime", "openvino")},
            "this_process_peak_rss_mb": round(peak_rss_mb())}
