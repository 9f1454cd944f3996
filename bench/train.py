"""The training loop's speed on this machine: a step as the loop ran it before 2026-12-16 against the loop
of now, and the scene pool drawn by one thread against two; rounds interleaved.

    linkvla-bench train [--steps 30] [--runs 3] [--scenes 400] [--threads 2] [--against REV]

Rows (the default recipe's model and batch, 32 sequences; medians over --runs rounds of each run's median step
after 3 warm-up steps):
  step, as before      Trainer.train_step in a plain loop: it draws its own batch, glibc's allocator as it is
  + freed memory kept  the same loop after train.allocator.keep_freed_memory()
  loop of now          train.loop.train() end to end, which keeps freed memory (the mean step from its
                       loss log's timestamps, which have 0.1 s resolution)
  code of REV          with --against: the second row's loop, importing git revision REV's source tree
                       (git archive, laid out by its pyproject's package-dir) instead of the installed one
Each step row runs in a process of its own (the allocator setting cannot be undone). The pool rows draw
--scenes training scenes with build_pool, workers 1 and --threads. Needs torch.
"""

from __future__ import annotations

import argparse
import io
import shutil
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
import tomllib
from pathlib import Path

from linkvla.profiling.report import Table

from .common import progress

NAME = "train"
HELP = "the training step and the scene pool's draw on this machine"
RUNS = 3

# One process per measurement; argv: mode, steps, threads. Prints the median step in ms.
STEP = """
import json, statistics, sys, tempfile, time
from pathlib import Path
import torch
from linkvla.core.shipped import TINY_TOKENIZER
from linkvla.train.allocator import keep_freed_memory
from linkvla.train.loop import TrainConfig, Trainer, train

mode, steps, threads = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
if len(sys.argv) > 4:  # another revision's source tree (--against): imported instead of the installed one
    sys.path.insert(0, sys.argv[4])
cfg = TrainConfig(scenes=64, hazards=0, world_views=0, steps=steps + 3, threads=threads, log_every=1, save_every=10**6)
if mode == "loop":
    with tempfile.TemporaryDirectory() as run:
        train(cfg, Path(run), TINY_TOKENIZER)
        elapsed = [json.loads(line)["elapsed_s"] for line in (Path(run) / "loss.jsonl").read_text().splitlines()]
    # elapsed_s is logged to 0.1 s: the mean over the steps after the warm-up, not each step's own time
    print((elapsed[-1] - elapsed[2]) / steps * 1e3)
else:
    if mode == "kept" and keep_freed_memory() is not None:
        raise SystemExit("keep_freed_memory: not glibc")
    torch.set_num_threads(threads)
    trainer = Trainer.create(cfg, TINY_TOKENIZER)
    times = []
    for i in range(steps + 3):
        t0 = time.perf_counter()
        trainer.train_step()
        if i >= 3:
            times.append((time.perf_counter() - t0) * 1e3)
    print(statistics.median(times))
"""

ROOT = Path(__file__).resolve().parents[1]
MODES = {"before": "step, as before", "kept": "+ freed memory kept", "loop": "loop of now"}


def step_ms(mode: str, steps: int, threads: int, tree: Path | None = None) -> float:
    argv = [sys.executable, "-c", STEP, mode, str(steps), str(threads), *([str(tree)] if tree else [])]
    done = subprocess.run(argv, capture_output=True, text=True, check=True)
    return float(done.stdout.strip().splitlines()[-1])


def source_tree(rev: str, into: Path) -> Path:
    """The linkvla package as commit `rev` has it, laid out for sys.path by that commit's pyproject package-dir."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    src, tree = into / "src", into / "tree"
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(src, filter="data")
    dirs = tomllib.loads((src / "pyproject.toml").read_text())["tool"]["setuptools"]["package-dir"]
    for package, folder in dirs.items():
        shutil.copytree(src / folder, tree.joinpath(*package.split(".")), dirs_exist_ok=True)
    return tree


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--steps", type=int, default=30, help="timed steps a run (default 30)")
    p.add_argument("--scenes", type=int, default=400, help="scenes the pool rows draw (default 400)")
    p.add_argument("--against", metavar="REV", help="add a row: the step (freed memory kept) with the code of git "
                   "revision REV, in the same rounds")


def run(args: argparse.Namespace) -> dict:
    from linkvla.export.config import preset
    from linkvla.train.data import build_pool

    modes = dict(MODES) | ({"against": f"+ freed memory kept, code of {args.against}"} if args.against else {})
    steps: dict[str, list[float]] = {m: [] for m in modes}
    pool: dict[int, list[float]] = {1: [], args.threads: []}
    with tempfile.TemporaryDirectory() as tmp:
        tree = source_tree(args.against, Path(tmp)) if args.against else None
        for _ in progress(range(args.runs), "train: rounds"):
            for m in modes:
                steps[m].append(step_ms("kept", args.steps, args.threads, tree) if m == "against"
                                else step_ms(m, args.steps, args.threads))
            for w in pool:
                t0 = time.perf_counter()
                build_pool(preset("tiny"), range(args.scenes), workers=w)
                pool[w].append((time.perf_counter() - t0) * 1e3 / args.scenes)
    med = {m: statistics.median(v) for m, v in steps.items()}
    return {"step_ms": {modes[m]: round(v, 1) for m, v in med.items()},
            "pool_ms_per_scene": {f"{w} worker(s)": round(statistics.median(v), 2) for w, v in pool.items()}}


def table(results: dict) -> Table:
    before = results["step_ms"][MODES["before"]]
    rows = [(f"step: {name}", ms, round(before / ms, 2)) for name, ms in results["step_ms"].items()]
    rows += [(f"pool, a scene: {name}", ms, "") for name, ms in results["pool_ms_per_scene"].items()]
    return Table(("measure", "ms", "speed-up against the step as before"), tuple(rows))
