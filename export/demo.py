"""linkvla-demo: what the toolkit can do so far, on the tiny preset (seeded random weights).

Tokenises a trajectory with the action codebook and decodes it back, then plans once with the torch
reference model (C2F and the AR baseline) and prints tokens and waypoints in metres. The weights are
random until the trained default model exists, so the waypoints carry no meaning yet; the token
round trip and the plan mechanics do.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from linkvla.runtime import build_prompt, load_tokenizer

from .config import preset
from .generate import generate_ar, generate_c2f
from .model import LinkVLA, init_weights
from .tokenizer import TINY_TOKENIZER


def _fmt(points: np.ndarray) -> str:
    return " ".join(f"({x:5.2f},{y:+5.2f})" for x, y in points)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="weights and input seed")
    parser.add_argument("--speed", type=float, default=6.0, help="ego speed in m/s")
    parser.add_argument("--target", type=float, nargs=2, default=(30.0, -4.0), metavar=("X", "Y"),
                        help="navigation target point in metres (x forward, y lateral)")
    parser.add_argument("--instruction", default="change to the left lane")
    args = parser.parse_args(argv)

    torch.manual_seed(args.seed)
    cfg = preset("tiny")
    model = init_weights(LinkVLA(cfg), seed=args.seed, std=0.2).eval()
    cb, layout = model.codebook, model.layout

    # 1. a gentle left curve, 1 m apart, through the codebook and back
    s = np.arange(1, 21, dtype=np.float64)
    curve = np.stack([s * np.cos(s / 60), -s * np.sin(s / 60) * 0.8], axis=1)
    tokens = cb.encode(curve)
    print(f"codebook: {cb.shape[0]} x {cb.shape[1]} = {len(cb)} action tokens (k={cb.k}, step={cb.step})")
    print(f"trajectory tokens (vocabulary ids): {layout.action_ids(tokens)[:8].tolist()} ...")
    print(f"trajectory   : {_fmt(curve[[0, 4, 9, 19]])}")
    print(f"decoded      : {_fmt(cb.decode(tokens)[[0, 4, 9, 19]])}")
    print(f"max error    : {np.abs(curve - cb.decode(tokens)).max():.3f} m")

    # 2. one plan with the torch reference model
    tok = load_tokenizer(TINY_TOKENIZER)
    prompt = build_prompt(tok, layout, cb, n_image_tokens=cfg.tiles_per_frame * cfg.tokens_per_tile,
                          speed=args.speed, target=np.array([args.target]), instruction=args.instruction)
    side = cfg.vision.image_size
    pixels = torch.randn(cfg.tiles_per_frame, 3, side, side, generator=torch.Generator().manual_seed(args.seed))
    report = {"prompt_tokens": len(prompt.ids)}
    for name, plan_fn in (("c2f", generate_c2f), ("ar", generate_ar)):
        t0 = time.perf_counter()
        plan = plan_fn(model, pixels, prompt)
        report[f"{name}_ms"] = round((time.perf_counter() - t0) * 1e3, 1)
        path, speed = plan.waypoints(model)
        print(f"{name.upper():>3} path  : {_fmt(path[[0, 9, 19]])}   speed: {_fmt(speed[[0, 9]])}")
        report[f"{name}_tokens"] = plan.tokens.tolist()
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
