"""Our decoder graphs against the onnxruntime-genai model builder's export of the same Qwen2 weights.

    # once: the decoder as a Hugging Face directory (written when --hf names a directory without config.json),
    linkvla-bench genai --hf QWEN2_HF_DIR
    # in a separate venv with onnxruntime-genai (it brings its own onnxruntime), genai's own builder:
    python -m onnxruntime_genai.models.builder -i QWEN2_HF_DIR -o GENAI_DIR -p int4 -e cpu
    # then both, with the same onnxruntime and session options, and genai's runtime in its venv:
    linkvla-bench genai --genai GENAI_DIR [--genai ...] [--hf QWEN2_HF_DIR] [--genai-python VENV/bin/python]

Default bundle: the cached internvl2-1b int8. With --hf, transformers' Qwen2ForCausalLM on the same weights
(float32, eager) is timed too; with --genai-python, genai's own runtime runs its models (bench/genai_native.py).
Phases: a 300-token prefill, a 30-token chunk on a 300-token cache (our refine graph), one decode step on a
330-token cache; medians of --runs after 2 warm-ups.
"""

from __future__ import annotations

import argparse
import copy
import json
import subprocess
from pathlib import Path

import numpy as np
from linkvla.profiling.report import Table
from linkvla.profiling.roofline import median_ms

from .common import BenchError, progress

NAME = "genai"
HELP = "our decoder graphs against onnxruntime-genai's builder models and transformers on the same weights"
RUNS = 7
PHASES = ("prefill_300", "chunk_30_on_300", "decode_on_330")
NATIVE = Path(__file__).with_name("genai_native.py")
VOCAB = 150000  # the prompt's ids are drawn below it: Qwen2's text vocabulary, as the peers' graphs have it


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bundle", nargs="?", type=Path, help="a real-size bundle (default: the cached internvl2-1b int8)")
    p.add_argument("--genai", type=Path, action="append", default=[], metavar="GENAI_DIR",
                   help="an onnxruntime-genai builder model of the same decoder weights (repeatable)")
    p.add_argument("--genai-python", help="the python of a venv with onnxruntime-genai: its own runtime's rows too")
    p.add_argument("--hf", type=Path, metavar="QWEN2_HF_DIR",
                   help="transformers' rows on this Hugging Face directory, written first if it has no config.json")


def _ms(runs: int, fn) -> float:
    return round(median_ms(fn, runs), 2)


def ours(bundle_dir: Path, threads: int, runs: int) -> dict:
    from linkvla.runtime.bundle import Bundle
    from linkvla.runtime.phases import Phases

    bundle = Bundle.open(bundle_dir, verify=False)
    ph = Phases(bundle, threads=threads)
    ids = np.random.default_rng(0).integers(0, min(VOCAB, bundle.layout.text_vocab), 300)
    no_img = (np.zeros((0, ph.width), np.float32), np.zeros(0, np.int64))
    _, _, cache = ph.prefill(ids, *no_img, 0, ph.empty_cache())
    coarse = np.arange(30) * 100
    _, _, cache330 = ph.prefill(np.arange(30) + 1000, *no_img, 300, cache)
    return {"prefill_300": _ms(runs, lambda: ph.prefill(ids, *no_img, 0, ph.empty_cache())),
            "chunk_30_on_300": _ms(runs, lambda: ph.refine(coarse, np.arange(300, 330), cache)),
            "decode_on_330": _ms(runs, lambda: ph.decode_step(5, 330, cache330))}


def genai(model_dir: Path, threads: int, runs: int) -> dict:
    import onnxruntime as ort
    from linkvla.runtime.phases import session_options

    onnx_file = next(model_dir.glob("*.onnx"))
    s = ort.InferenceSession(str(onnx_file), session_options(threads), providers=["CPUExecutionProvider"])
    inputs = {i.name: i for i in s.get_inputs()}
    past = [n for n in inputs if n.startswith("past_key_values")]
    dec = json.loads((model_dir / "genai_config.json").read_text())["model"]["decoder"]
    kv_shape = (1, dec["num_key_value_heads"], 0, dec["head_size"])  # the graph names head dim symbolically
    kv_type = np.float16 if "float16" in inputs[past[0]].type else np.float32
    outputs = [o.name for o in s.get_outputs()]

    def feed(ids: np.ndarray, cache: list[np.ndarray] | None, past_len: int) -> dict:
        t = len(ids)
        f = {"input_ids": ids.reshape(1, t).astype(np.int64),
             "attention_mask": np.ones((1, past_len + t), np.int64)}
        if "position_ids" in inputs:
            f["position_ids"] = np.arange(past_len, past_len + t, dtype=np.int64)[None]
        empty = np.zeros((1, kv_shape[1], 0, kv_shape[3]), kv_type)
        f.update({n: (cache[i] if cache is not None else empty) for i, n in enumerate(past)})
        return f

    def run(ids, cache, past_len):
        out = s.run(outputs, feed(ids, cache, past_len))
        return [o for n, o in zip(outputs, out, strict=True) if n.startswith("present")]

    ids = np.random.default_rng(0).integers(0, VOCAB, 300)
    cache = run(ids, None, 0)
    cache330 = run(np.arange(30) + 1000, cache, 300)
    return {"prefill_300": _ms(runs, lambda: run(ids, None, 0)),
            "chunk_30_on_300": _ms(runs, lambda: run(np.arange(30) * 100, cache, 300)),
            "decode_on_330": _ms(runs, lambda: run(np.array([5]), cache330, 330)),
            "inputs": sorted(inputs)[:4]}


def hf_eager(hf_dir: Path, threads: int, runs: int) -> dict:
    import torch
    import transformers

    torch.set_num_threads(threads)
    model = transformers.Qwen2ForCausalLM.from_pretrained(str(hf_dir), dtype=torch.float32).eval()
    ids = torch.from_numpy(np.random.default_rng(0).integers(0, VOCAB, 300))[None]

    def cache_after(tokens: torch.Tensor, past=None):
        return model(input_ids=tokens, past_key_values=past, use_cache=True).past_key_values

    with torch.no_grad():
        c300 = cache_after(ids)
        c330 = cache_after(torch.arange(30)[None] + 1000, copy.deepcopy(c300))
        return {"prefill_300": _ms(runs, lambda: model(input_ids=ids, use_cache=True)),
                "chunk_30_on_300": _ms(runs, lambda: model(input_ids=torch.arange(30)[None] * 100,
                                                           past_key_values=copy.deepcopy(c300), use_cache=True)),
                "decode_on_330": _ms(runs, lambda: model(input_ids=torch.tensor([[5]]),
                                                         past_key_values=copy.deepcopy(c330), use_cache=True))}


def native_rows(python: str, models: list[Path], prompt_tokens: int, threads: int) -> dict:
    """onnxruntime-genai's models timed by genai's own runtime, in its own venv (it brings its onnxruntime)."""
    done = subprocess.run([python, str(NATIVE), "--prompt-tokens", str(prompt_tokens), "--threads", str(threads),
                           *map(str, models)], capture_output=True, text=True)
    if done.returncode != 0:
        raise BenchError(f"{NATIVE.name} under {python} failed: {done.stderr.strip()[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run(args: argparse.Namespace) -> dict:
    if args.bundle is None:
        from linkvla.export.cache_export import ensure_default_bundle

        args.bundle = ensure_default_bundle("int8", "internvl2-1b")
    rows = {"ours": ours(args.bundle, args.threads, args.runs)}
    if args.hf is not None:
        if not (args.hf / "config.json").is_file():
            from .qwen2_hf import write_qwen2_hf

            write_qwen2_hf(args.hf)
        rows["transformers eager (float32)"] = hf_eager(args.hf, args.threads, args.runs)
    for d in progress(args.genai, "genai: builder models"):
        rows[f"genai {d.name}, our onnxruntime"] = genai(d, args.threads, args.runs)
    if args.genai_python and args.genai:
        native = native_rows(args.genai_python, args.genai, 300, args.threads)
        rows.update({f"genai {name}, genai's runtime": r for name, r in native.items()})
    return {"bundle": str(args.bundle), "rows": rows}


def table(results: dict) -> Table:
    ours_ = results["rows"]["ours"]
    return Table(("decoder", "prefill 300 ms", "30 on 300 ms", "decode step ms", "ours / this, decode"),
                 tuple((name, r["prefill_300"], r["chunk_30_on_300"], r["decode_on_330"],
                        round(ours_["decode_on_330"] / r["decode_on_330"], 2)) for name, r in results["rows"].items()))
