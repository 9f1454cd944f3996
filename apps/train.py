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
from linkvla.train.action_init import ACTION_INITS
from linkvla.train.loop import KERNELS, TrainConfig, saved_config, train
from linkvla.train.sequences import REDREAM_MODES, REDREAM_ROADS


def _parser(d: TrainConfig) -> argparse.ArgumentParser:
    """The flags, their defaults `d`'s: TrainConfig()'s for a new run, the saved run's for --resume."""
    ld, sd = d.loss, d.sequences
    p = argparse.ArgumentParser(prog="linkvla-train", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n", 2)[2])
    p.add_argument("-o", "--out", type=Path, required=True, help="run directory (state, loss log, checkpoint/)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last saved step, by "
                   "default with the settings it was started with (a flag that would train other weights is refused)")
    p.add_argument("--steps", type=int, default=d.steps, help=f"optimiser steps (default {d.steps})")
    p.add_argument("--scenes", type=int, default=d.scenes, help=f"training scenes, seeds 0..N-1 (default {d.scenes})")
    p.add_argument("--hazards", type=int, default=d.hazards,
                   help=f"extra scenes without instruction per stop-line / lead-car hazard (default {d.hazards})")
    p.add_argument("--recovery", type=int, default=d.recovery,
                   help=f"scenes seen from off the lane centre, some at a crawl (sim/recovery.py; default {d.recovery})")
    p.add_argument("--free-speed", type=float, default=d.free_speed,
                   help="m/s the scenes' careful driver, lane changes and drives towards an object speed up to on a free "
                        f"road, the scenes then from standstill (sim.scene.free_road); 0 keeps the speed (default {d.free_speed:g})")
    p.add_argument("--world-views", type=int, default=d.world_views,
                   help="frames of the closed-loop world's own routes, driven by the expert with noise and labelled with "
                        f"its clean plan (sim/world_views.py; default {d.world_views})")
    p.add_argument("--world-dreams", type=float, default=d.world_dreams,
                   help="probability that a world view on a clear road comes again, told to slow as the world did not "
                        f"(sim/world_views.py, speed dreams; default {d.world_dreams:g})")
    p.add_argument("--world-drive-offs", type=float, default=d.world_drive_offs,
                   help="probability that a camera frame under a lane change or an objects order is also kept at a "
                        f"crawl, labelled with the drive-off (sim/world_views.py; default {d.world_drive_offs:g})")
    p.add_argument("--recovery-crawl", type=float, default=d.recovery_crawl,
                   help=f"share of the recovery scenes at a crawl, 0 .. 1 m/s (default {d.recovery_crawl})")
    p.add_argument("--batch", type=int, default=d.batch, help=f"sequences per step (default {d.batch})")
    p.add_argument("--lr", type=float, default=d.lr, help=f"peak learning rate (default {d.lr})")
    p.add_argument("--seed", type=int, default=d.seed, help="initialisation and batch-order seed")
    p.add_argument("--threads", type=int, default=d.threads,
                   help=f"torch threads, and threads that render the scene pool (default {d.threads})")
    p.add_argument("--minutes", type=float, default=0.0, help="stop (resumably) after this many minutes")
    p.add_argument("--one-hot", action="store_true", default=not ld.soft_labels,
                   help="one-hot action targets instead of spatial soft labels")
    p.add_argument("--lambda", dest="lam", type=float, default=ld.understanding_weight,
                   help=f"weight of the action-understanding loss (default {ld.understanding_weight})")
    p.add_argument("--grounding", type=float, default=ld.grounding_weight,
                   help=f"weight of the image-grounding term, 0 to train without it (default {ld.grounding_weight}; "
                        "docs/training.md)")
    p.add_argument("--motion", type=float, default=ld.motion_weight,
                   help=f"weight of the motion-grounding term on the understanding sequences' speed tokens, 0 to train "
                        f"without it (default {ld.motion_weight}; docs/training.md)")
    p.add_argument("--p-understanding", type=float, default=sd.p_understanding,
                   help=f"share of [V, A, L] understanding sequences (default {sd.p_understanding})")
    p.add_argument("--p-commentary", type=float, default=sd.p_commentary,
                   help=f"share of generation sequences with commentary (default {sd.p_commentary})")
    p.add_argument("--p-redream", type=float, default=sd.p_redream,
                   help=f"share of understanding sequences that caption another family's trajectory on the scene's "
                        f"road (default {sd.p_redream}: the scenes' own; docs/training.md)")
    p.add_argument("--redream-modes", nargs="+", choices=REDREAM_MODES, default=list(sd.redream_modes),
                   help="the families a redreamed caption is drawn from (default: all of them)")
    p.add_argument("--redream-roads", choices=REDREAM_ROADS, default=sd.redream_roads,
                   help="the roads a caption is redreamed on: all, or clear ones (no stop line, no lead car; "
                        f"default {sd.redream_roads})")
    p.add_argument("--kernels", choices=KERNELS, default=d.kernels,
                   help=f"how the action term, attention and AdamW are computed (default {d.kernels}): fused, in fewer "
                        "passes; reference, autograd's written-out forms, as the default before 2026-12-17 was trained (the "
                        "same functions, not the same bits; docs/training.md)")
    p.add_argument("--action-init", choices=ACTION_INITS, default=d.action_init,
                   help=f"how the action tokens' embedding rows start (default {d.action_init}): random, as every other row; "
                        "geometric, as sinusoids of their cells' place on the ground (docs/training.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (the loss log is written anyway)")
    return p


def _config(args: argparse.Namespace, d: TrainConfig) -> TrainConfig:
    return dataclasses.replace(
        d, steps=args.steps, scenes=args.scenes, hazards=args.hazards, recovery=args.recovery,
        recovery_crawl=args.recovery_crawl, free_speed=args.free_speed,
        world_views=args.world_views, world_dreams=args.world_dreams,
        world_drive_offs=args.world_drive_offs, batch=args.batch, lr=args.lr, seed=args.seed,
        threads=args.threads, kernels=args.kernels, action_init=args.action_init, time_limit_s=args.minutes * 60.0,
        warmup=d.warmup if args.steps == d.steps else min(TrainConfig.warmup, max(1, args.steps // 10)),
        loss=dataclasses.replace(d.loss, soft_labels=not args.one_hot, understanding_weight=args.lam,
                                 grounding_weight=args.grounding, motion_weight=args.motion),
        sequences=dataclasses.replace(d.sequences, p_understanding=args.p_understanding, p_commentary=args.p_commentary,
                                      p_redream=args.p_redream, redream_modes=tuple(args.redream_modes),
                                      redream_roads=args.redream_roads),
    )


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
