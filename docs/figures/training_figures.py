"""The training sequence's attention mask and the default model's loss curve.

    .venv/bin/python docs/figures/training_figures.py [RUN_DIR]

training-mask.png: sequence_mask of one generation sequence (prompt with commentary, the C2F block, the
AR chain) of a synthetic scene, the tiny preset's tokenizer. training-grounding.png: the tiles of two
scenes as the model sees them, each image token's box coloured by its grounding label
(train/grounding.py). training-motion.png: the speed over time of one dreamer trajectory per speed family,
each speed waypoint marked by its motion label (train/motion.py). training-loss.png: RUN_DIR/loss.jsonl
(default: the committed default model's run is not kept, so give the run directory linkvla-train wrote).
"""

import json
import sys
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from linkvla.core.prompt import load_tokenizer  # noqa: E402
from linkvla.export.config import preset  # noqa: E402
from linkvla.export.default_model import default_model  # noqa: E402
from linkvla.runtime.preprocess import preprocess  # noqa: E402
from linkvla.sim.render import LABELS, render  # noqa: E402
from linkvla.sim.scene import redream, sample_scene  # noqa: E402
from linkvla.train.data import image_spec  # noqa: E402
from linkvla.train.grounding import token_labels  # noqa: E402
from linkvla.train.motion import MOTIONS, interval_speeds, motion_labels  # noqa: E402
from linkvla.train.sequences import AR, BLOCK, SequenceOptions, Vocabulary, collate, make_sequence, sequence_mask  # noqa: E402

HERE = Path(__file__).parent


def mask_figure() -> None:
    model, tok_file = default_model()
    cfg = model.cfg
    vocab = Vocabulary(tokenizer=load_tokenizer(tok_file), layout=model.layout, codebook=model.codebook,
                       schedule=model.schedule, n_image_tokens=cfg.tiles_per_frame * cfg.tokens_per_tile)
    seq = make_sequence(sample_scene(3, "lane_change"), vocab, np.random.default_rng(0),
                        SequenceOptions(p_understanding=0.0, p_commentary=1.0, coarse_jitter=0.0))
    batch = collate([seq], pad_id=0)
    m = sequence_mask(batch.segments)[0, 0].numpy()
    fig, ax = plt.subplots(figsize=(7, 7))
    ax.imshow(m, cmap="Greys", interpolation="nearest")
    p, nb = int((seq.segments < BLOCK).sum()), int((seq.segments == BLOCK).sum())
    na = int((seq.segments == AR).sum())
    for edge in (p, p + nb):
        ax.axhline(edge - 0.5, color="tab:red", lw=0.8)
        ax.axvline(edge - 0.5, color="tab:red", lw=0.8)
    img = seq.image_positions
    ax.annotate("image block", (img.mean(), img.mean()), xytext=(p * 0.55, p * 0.25), fontsize=8,
                arrowprops=dict(arrowstyle="->", lw=0.6))
    ax.text(p / 2, p + nb / 2, "block sees the prompt", ha="center", va="center", fontsize=8, color="tab:blue")
    ax.text(p + nb / 2, p + nb / 2, "and itself", ha="center", va="center", fontsize=7, color="white")
    ax.text(p + nb + na / 2, p + nb + na * 0.2, "chain: causal,\nnever the block", ha="center", fontsize=7, color="tab:blue")
    ax.set_title(f"Training attention mask (query rows, key columns): prompt {p} tokens incl. commentary,\n"
                 f"C2F block {nb}, AR chain {na}; both continue the prompt at positions {p}..", fontsize=9)
    ax.set_xlabel("key")
    ax.set_ylabel("query")
    fig.tight_layout()
    fig.savefig(HERE / "training-mask.png", dpi=110)


def grounding_figure() -> None:
    cfg = preset("tiny")
    spec = image_spec(cfg)
    patch = cfg.vision.patch_size
    colours = {1: "tab:orange", 2: "tab:purple", 3: "tab:red", 4: "tab:cyan"}
    scenes = [next(sample_scene(i, "objects") for i in range(50) if sample_scene(i, "objects").objects[0].offset < 0),
              next(sample_scene(i) for i in range(300) if sample_scene(i).lead is not None and sample_scene(i).objects)]
    fig, axes = plt.subplots(len(scenes), 1, figsize=(7, 3.6 * len(scenes)))
    for ax, scene in zip(axes, scenes, strict=True):
        tiles = preprocess(render(scene), spec)  # (N, 3, S, S)
        rgb = tiles.transpose(0, 2, 3, 1) * np.asarray(spec.std) + np.asarray(spec.mean)  # (N, S, S, 3)
        ax.imshow(np.concatenate(list(rgb.clip(0, 1)), axis=1))  # the 2 x 1 tiles side by side
        labels = token_labels(scene, spec, patch)
        side = 2 * patch  # a token covers 2 x 2 patches (pixel shuffle)
        per_row = spec.tile_size // side
        for k, label in enumerate(labels):
            tile, cell = divmod(k, per_row * per_row)
            y, x = divmod(cell, per_row)
            x0, y0 = tile * spec.tile_size + x * side, y * side
            edge = colours.get(int(label), "white")
            ax.add_patch(plt.Rectangle((x0 - 0.5, y0 - 0.5), side, side, fill=bool(label), alpha=0.45 if label else 0.25,
                                       facecolor=edge, edgecolor="white", lw=0.4))
        ax.set_axis_off()
        present = sorted({int(v) for v in labels} - {0})
        ax.set_title(f"scene {scene.seed} ({scene.mode}): " + ", ".join(f"{LABELS[c]} ({colours[c][4:]})" for c in present)
                     + f"; {len(labels)} image tokens", fontsize=8)
    fig.suptitle("Grounding labels: what each image token shows, the training-only head's target", fontsize=9)
    fig.tight_layout()
    fig.savefig(HERE / "training-grounding.png", dpi=110)


def motion_figure() -> None:
    """Mean speed over each 0.25 s interval, as motion_labels computes it, for one road under five families."""
    base = sample_scene(4, "faster")
    colours = dict(zip(MOTIONS, ("white", "tab:green", "tab:orange", "tab:red"), strict=True))
    lines = {"faster": "tab:blue", "target_speed": "tab:purple", "none": "tab:brown", "slower": "tab:olive", "stop": "tab:pink"}
    fig, ax = plt.subplots(figsize=(7, 3.6))
    t = 0.25 * np.arange(0, 11)
    for k, (mode, line) in enumerate(lines.items()):
        scene = redream(base, mode, np.random.default_rng(k))  # "none": the expert's trajectory
        pts = scene.truth.speed
        v = interval_speeds(pts)  # (10,)
        labels = motion_labels(scene.speed, pts)
        name = mode.replace("_", " ") + (f" ({scene.target_speed:.0f} m/s)" if scene.target_speed else "")
        ax.step(t, np.concatenate([[scene.speed], v]), where="pre", lw=1, color=line, label=name)
        ax.scatter(t[1:], v, c=[colours[MOTIONS[c]] for c in labels], s=28, zorder=3, edgecolor="black", lw=0.4)
    for m, c in colours.items():
        ax.scatter([], [], c=c, s=28, edgecolor="black", lw=0.4, label=f"label: {m}")
    ax.set_xlabel("t (s): speed waypoints at 0.25 .. 2.5 s")
    ax.set_ylabel("mean speed over the interval (m/s)")
    ax.set_title(f"Motion labels (train/motion.py) on one road at {base.speed:.1f} m/s: the target speed holds "
                 "where faster keeps speeding up", fontsize=8)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(HERE / "training-motion.png", dpi=110)


def loss_figure(run: Path) -> None:
    log = [json.loads(line) for line in (run / "loss.jsonl").read_text().splitlines()]
    steps = np.array([r["step"] for r in log])
    fig, ax = plt.subplots(figsize=(7, 3.6))
    for term, style in (("action", "-"), ("commentary", "--"), ("understanding", ":"), ("grounding", "-."),
                        ("motion", (0, (3, 1, 1, 1, 1, 1)))):
        if term in log[0]:
            ax.plot(steps, [r[term] for r in log], style, label=term)
    ax.set_yscale("log")
    ax.set_xlabel("step (batch 32)")
    ax.set_ylabel("loss")
    ax.axhline(2.67, color="0.5", lw=0.6)
    ax.text(steps[-1], 2.3, "entropy of the soft label (2.67): the action term's floor", ha="right", fontsize=7, color="0.4")
    minutes = log[-1]["elapsed_s"] / 60
    ax.set_title(f"linkvla-train, tiny preset, 2 CPU cores: {steps[-1]} steps in {minutes:.1f} min wall clock "
                 "(rendering included; the CPU: docs/model-card.md)", fontsize=8)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(HERE / "training-loss.png", dpi=110)


if __name__ == "__main__":
    mask_figure()
    grounding_figure()
    motion_figure()
    if len(sys.argv) > 1:
        loss_figure(Path(sys.argv[1]))
    print("wrote", *(p.name for p in HERE.glob("training-*.png")))
