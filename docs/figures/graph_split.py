"""Draws docs/figures/graph-split.png: the four ONNX graphs, what flows between them, the shared weights.

    .venv/bin/python docs/figures/graph_split.py
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

OUT = Path(__file__).with_name("graph-split.png")
GRAPH, HOST, DATA = "#cfe3ff", "#f3f3f3", "#ffe9c7"


def box(ax, x, y, w, h, text, color, size=9.5, bold=False):
    ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.02,rounding_size=0.08", fc=color, ec="0.25", lw=1))
    ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=size, weight="bold" if bold else "normal")


def arrow(ax, a, b, text="", style="-|>", color="0.2", dy=0.12, ls="-"):
    ax.add_patch(FancyArrowPatch(a, b, arrowstyle=style, mutation_scale=12, color=color, lw=1.1, linestyle=ls))
    if text:
        ax.text((a[0] + b[0]) / 2, (a[1] + b[1]) / 2 + dy, text, ha="center", va="bottom", fontsize=8, color="0.15")


def main() -> None:
    fig, ax = plt.subplots(figsize=(13, 6.2))
    ax.set(xlim=(0, 13), ylim=(0, 6.4))
    ax.axis("off")
    box(ax, 0.2, 4.6, 1.9, 0.9, "camera frame\ncrop, 2 tiles\n(runtime, OpenCV)", HOST, 8.5)
    box(ax, 0.2, 2.7, 1.9, 1.1, "prompt ids\nspeed, target tokens,\ninstruction, [PG][WG]\n(runtime, tokenizers)", HOST, 8)
    box(ax, 2.8, 4.6, 1.8, 0.9, "vision.onnx", GRAPH, 11, True)
    box(ax, 5.3, 2.6, 2.0, 1.3, "prefill.onnx\ncausal, T ≥ 2\nimage rows spliced\ninside the graph", GRAPH, 9.5, True)
    box(ax, 8.0, 4.7, 2.1, 1.0, "interpolate\nfrom (0, 0), encode\n(runtime, numpy)", HOST, 8.5)
    box(ax, 10.8, 2.6, 2.0, 1.3, "refine.onnx\n30 tokens, one pass\nno mask, argmax\ninside the graph", GRAPH, 9.5, True)
    box(ax, 8.0, 0.6, 2.1, 1.1, "decode.onnx\none token\ncommentary, AR", GRAPH, 9.5, True)
    box(ax, 10.8, 0.6, 2.0, 1.1, "20 path + 10 speed\nwaypoints (m)\n(runtime, codebook)", HOST, 8.5)
    box(ax, 2.6, 0.35, 4.3, 1.0, "weights.bin: each tensor once (content hash)\nembedding, 24 decoder layers, heads: shared\n"
        "by prefill, refine, decode; vision weights", DATA, 8.5)
    arrow(ax, (2.1, 5.05), (2.8, 5.05), "tiles")
    arrow(ax, (4.6, 5.0), (5.9, 3.9), "image_embeds\n(N·256, 896)", dy=0.05)
    arrow(ax, (2.1, 3.25), (5.3, 3.25), "input_ids, image_positions, position_ids")
    arrow(ax, (7.3, 3.6), (8.4, 4.7), "goal_logits (2, K)\n→ 2 endpoints", dy=-0.05)
    arrow(ax, (10.1, 5.2), (11.5, 3.9), "30 coarse tokens", dy=0.05)
    arrow(ax, (7.3, 2.9), (10.8, 2.9), "KV cache (24 × key, value)", color="#1f5fbf")
    arrow(ax, (6.8, 2.6), (8.4, 1.7), "cache, last_logits", color="#1f5fbf", dy=-0.35)
    arrow(ax, (11.8, 2.6), (11.8, 1.7), "refined_tokens", dy=0.0)
    arrow(ax, (10.1, 1.15), (10.8, 1.15), "")
    for graph_edge in ((3.7, 4.6), (6.3, 2.6), (9.05, 1.7), (11.8, 2.6)):  # vision, prefill, decode, refine
        arrow(ax, (4.75, 1.35), graph_edge, style="-", color="#c58a1a", ls=":")
    ax.text(6.5, 6.15, "linkvla bundle: four graphs, one weights file; numpy does the geometry between them",
            ha="center", fontsize=11, weight="bold")
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
