"""onnxruntime-genai timed with its own runtime (og.Generator), for the peer table of docs/performance.md.

Run in a venv with onnxruntime-genai installed (it brings its own onnxruntime), after its model builder:
    python profiles/bench_genai_native.py [--prompt-tokens N] GENAI_DIR [GENAI_DIR ...]
Same phases as profiles/bench_genai.py (an N-token prefill, default 300, a 30-token chunk on it, one decode
step; the keys keep the names of the 300-token default); median of 7 after 2 warm-ups; 2 pinned cores, 2 intra-op threads
(written into each genai_config.json). The decode step is timed on the second generate_next_token: the
first only samples from logits that append_tokens already computed.
"""
import json
import os
import statistics
import sys
import time

import numpy as np
import onnxruntime_genai as og

os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:2])
args = sys.argv[1:]
n = 300
if args[:1] == ["--prompt-tokens"]:
    n, args = int(args[1]), args[2:]
out = {}
for d in args:
    cfg_path = os.path.join(d, "genai_config.json"); cfg = json.load(open(cfg_path))
    so = cfg["model"]["decoder"].setdefault("session_options", {})
    so["intra_op_num_threads"] = 2; so["inter_op_num_threads"] = 1
    json.dump(cfg, open(cfg_path, "w"), indent=1)
    model = og.Model(d)
    ids300 = np.random.default_rng(0).integers(0, 150000, n).astype(np.int32)
    ids30 = (np.arange(30) * 100).astype(np.int32)
    res = {"prefill_300": [], "chunk_30_on_300": [], "decode_on_330": []}
    for r in range(9):
        p = og.GeneratorParams(model); p.set_search_options(max_length=n + 100)
        g = og.Generator(model, p)
        t0 = time.perf_counter(); g.append_tokens(ids300); t1 = time.perf_counter()
        g.append_tokens(ids30); t2 = time.perf_counter()
        g.generate_next_token(); t2 = time.perf_counter(); g.generate_next_token(); t3 = time.perf_counter()  # the second step runs the forward pass
        if r >= 2:
            res["prefill_300"].append((t1 - t0) * 1e3); res["chunk_30_on_300"].append((t2 - t1) * 1e3); res["decode_on_330"].append((t3 - t2) * 1e3)
    out[os.path.basename(d)] = {k: round(statistics.median(v), 2) for k, v in res.items()}
print(json.dumps(out))
