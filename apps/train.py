"""linkvla-train: train the tiny LinkVLA on the synthetic world (2 CPU cores; docs/model-card.md says how long).

    linkvla-train -o runs/default                  # the recipe of the committed default model
    linkvla-train -o runs/default --resume         # continue an interrupted run, with its own settings
    linkvla-train -o runs/quick --steps 50 --scenes 64 --hazards 4
    linkvla-export runs/default/checkpoint --quantize -o bundle
    torchrun --nproc-per-node 2 -m linkvla.apps.train -o runs/ddp --threads 1   # data-parallel, same weights
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from linkvla.core.shipped import TINY_TOKENIZER
from linkvla.train.flags import add_flags, from_flags
from linkvla.train.loop import TrainConfig, saved_config, train


def _parser(d: TrainConfig) -> argparse.ArgumentParser:
    """The flags, their defaults `d`'s: TrainConfig()'s for a new run, the saved run's for --resume. The recipe's
    flags come from TrainConfig's fields (train/flags.py); the rest say where the run goes and how it is watched."""
    p = argparse.ArgumentParser(prog="linkvla-train", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    p.add_argument("-o", "--out", type=Path, required=True, help="run directory (state, loss log, checkpoint/)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last saved step, by "
                   "default with the settings it was started with (a flag that would train other weights is refused)")
    add_flags(p, d)
    p.add_argument("--minutes", type=float, default=0.0, help="stop (resumably) after this many minutes")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (the loss log is written anyway)")
    return p


def _config(args: argparse.Namespace, d: TrainConfig) -> TrainConfig:
    cfg = from_flags(args, d)
    # a run shorter than the recipe's warms up over a tenth of its steps, at most the recipe's warm-up
    warmup = d.warmup if cfg.steps == d.steps else min(TrainConfig.warmup, max(1, cfg.steps // 10))
    return dataclasses.replace(cfg, time_limit_s=args.minutes * 60.0, warmup=warmup)


def main(argv: list[str] | None = None) -> int:
    d = TrainConfig()
    args = _parser(d).parse_args(argv)
    try:
        if args.resume and (args.out / "state.pt").exists():
            # the run's own recipe becomes the default, so that `--resume` alone continues it
            d = saved_config(args.out)
            args = _parser(d).parse_args(argv)
        cfg = _config(args, d)
    except ValueError as e:
        print(f"linkvla-train: {e}", file=sys.stderr)
        return 2
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm
    try:
        trainer = train(cfg, args.out, TINY_TOKENIZER, resume=args.resume, bar=bar)
    except (FileExistsError, ValueError) as e:
        print(f"linkvla-train: {e}", file=sys.stderr)
        return 1
    state = "finished" if trainer.step >= cfg.steps else f"stopped at step {trainer.step} of {cfg.steps} (--resume continues)"
    if trainer.ranks.main:
        print(f"{state}; checkpoint: {args.out / 'checkpoint'} (loss log: {args.out / 'loss.jsonl'})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
