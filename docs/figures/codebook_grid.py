"""Draws docs/figures/codebook-grid.png: the log-scaled action grid against a uniform grid of equal size.

    .venv/bin/python docs/figures/codebook_grid.py
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from linkvla.runtime import ActionCodebook  # noqa: E402

OUT = Path(__file__).with_name("codebook-grid.png")

def main() -> None:
    cb = ActionCodebook()
    nx, ny = cb.shape
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2))
    # Cell edges lie half a step either side of each bin centre in log space.
    bx = np.arange(nx + 1) - 0.5
    by = np.arange(-(ny // 2), ny // 2 + 2) - 0.5
    x_edges = np.clip(np.sign(bx) * np.expm1(np.abs(bx) * cb.step) / cb.k, *cb.x_range)
    y_edges = np.clip(np.sign(by) * np.expm1(np.abs(by) * cb.step) / cb.k, *cb.y_range)
    ux = np.linspace(*cb.x_range, nx + 1)
    uy = np.linspace(*cb.y_range, ny + 1)
    for ax, (xe, ye), title in ((axes[0], (x_edges, y_edges), f"log grid, k={cb.k:g} ({nx} x {ny})"),
                                (axes[1], (ux, uy), f"uniform grid ({nx} x {ny})")):
        ax.vlines(ye, xe[0], xe[-1], lw=0.3, color="0.3")
        ax.hlines(xe, ye[0], ye[-1], lw=0.3, color="0.3")
        ax.set(title=title, xlabel="y lateral [m]", ylabel="x forward [m]", xlim=cb.y_range, ylim=cb.x_range)
        ax.set_aspect("equal")
    centres = cb.decode(np.arange(nx) * ny + ny // 2)[:, 0]
    axes[2].semilogy(centres[1:], np.diff(centres), "o-", ms=3, label="log grid")
    axes[2].axhline(50 / nx, color="C1", label="uniform grid")
    axes[2].set(title="cell size along x on the centre line", xlabel="x forward [m]", ylabel="cell size [m]")
    axes[2].legend()
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)
    print(f"wrote {OUT}")

if __name__ == "__main__":
    main()
