"""onnxruntime-genai timed by its own runtime (og.Generator): the native rows of `linkvla-bench genai` and `peers`.

It runs in a venv with onnxruntime-genai (which brings its own onnxruntime), after genai's model builder, so it
imports nothing of linkvla; linkvla-bench starts it with --genai-python and reads the JSON line it prints:
    python bench/genai_native.py [--prompt-tokens N] [--threads T] GENAI_DIR [GENAI_DIR ...]
Phases as `linkvla-bench genai` times them: an N-token prefill (default 300), a 30-token chunk on it, one
decode step; the keys keep the names of the 300-token default. Median of 7 after 2 warm-ups, T pinned cores and
T intra-op threads (written into each genai_config.json). The decode step is timed on the second
generate_next_token: the first only samples from logits that append_tokens already computed.
"""

import argparse
import json
import os
import statistics
import time

import numpy as np
import onnxruntime_genai as og


def phases(model_dir: str, n: int, threads: int) -> dict:
    cfg_path = os.path.join(model_dir, "genai_config.json")
    with open(cfg_path) as f:
        cfg = json.load(f)
    so = cfg["model"]["decoder"].setdefault("session_options", {})
    so["intra_op_num_threads"], so["inter_op_num_threads"] = threads, 1
    with open(cfg_path, "w") as f:
        json.dump(cfg, f, indent=1)
    model = og.Model(model_dir)
    ids = np.random.default_rng(0).integers(0, 150000, n).astype(np.int32)
    chunk = (np.arange(30) * 100).astype(np.int32)
    times: dict[str, list[float]] = {"prefill_300": [], "chunk_30_on_300": [], "decode_on_330": []}
    for r in range(9):
        params = og.GeneratorParams(model)
        params.set_search_options(max_length=n + 100)
        g = og.Generator(model, params)
        t0 = time.perf_counter()
        g.append_tokens(ids)
        t1 = time.perf_counter()
        g.append_tokens(chunk)
        t2 = time.perf_counter()
        g.generate_next_token()
        t3 = time.perf_counter()
        g.generate_next_token()  # the forward pass of one token
        t4 = time.perf_counter()
        if r >= 2:
            times["prefill_300"].append((t1 - t0) * 1e3)
            times["chunk_30_on_300"].append((t2 - t1) * 1e3)
            times["decode_on_330"].append((t4 - t3) * 1e3)
    return {k: round(statistics.median(v), 2) for k, v in times.items()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("models", nargs="+")
    p.add_argument("--prompt-tokens", type=int, default=300)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: args.threads])
    print(json.dumps({os.path.basename(os.path.normpath(d)): phases(d, args.prompt_tokens, args.threads)
                      for d in args.models}))


if __name__ == "__main__":
    main()
