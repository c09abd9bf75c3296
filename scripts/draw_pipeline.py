"""Draw the course's pipeline figure into docs/img/pipeline.png (boxes of the method; the paper's
Fig. 1 is its graphical model, drawn by scripts/draw_graphical_model.py).

Usage: `python scripts/draw_pipeline.py [--out PATH]`; matplotlib only, no data needed, ~1 s.
The toy 2-D object above each stage is an illustration, not a result.
"""

import argparse
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

from minireg.scene import MODEL_COLOR, SOURCE_COLOR

OUT = Path(__file__).resolve().parents[1] / "docs" / "img" / "pipeline.png"
STAGES = [  # (title, formula, note, toy pose of the scan: angle [rad], shift)
    ("source scan + model", r"$X$ (scan), $M$ (model)", "pair, unknown $H_0$", (1.0, (0.9, 0.5))),
    ("forward diffusion", r"$H_t \sim q(H_t \mid H_0)$", "Eq. 5-6, training;\nat test $H_T = I$",
     (0.6, (0.5, -0.4))),
    ("surrogate $f_\\theta$", r"$\hat H_0 = f_\theta(H_t X, M)\, H_t$", ("DCP / RPMNet, Eq. 11;\n"
     "trained with Eq. 13"), (0.25, (0.2, 0.15))),
    ("posterior step", (r"$H_{t-1}=\mathrm{Exp}(\lambda_0\,\mathrm{Log}\,\hat H_0$" "\n"
     r"$+\,\lambda_1\,\mathrm{Log}\,H_t)$"), "Eq. 12 (Eq. 9 adds noise)", (0.1, (0.08, 0.05))),
    ("registered: $H_0$", r"$H_0 X \approx M$", "after $T$ steps (5 at test)", (0.0, (0.0, 0.0))),
]


def toy_object(n=60):
    """A 2-D 'C'-shaped model and the part of it a scan sees (the upper half)."""
    a = np.linspace(0.5, 2 * np.pi - 0.5, n)
    model = np.c_[np.cos(a), np.sin(a)] * 0.8
    return model, model[model[:, 1] > -0.1]


def draw_toy(ax, pose):
    model, scan = toy_object()
    angle, shift = pose
    c, s = np.cos(angle), np.sin(angle)
    moved = scan @ np.array([[c, s], [-s, c]]) + np.asarray(shift)
    ax.scatter(*model.T, s=9, color=MODEL_COLOR)
    ax.scatter(*moved.T, s=9, color=SOURCE_COLOR)
    ax.set(xlim=(-1.0, 1.8), ylim=(-0.95, 1.45), aspect="equal")
    ax.axis("off")


def arrow(fig, start, end, **kw):
    fig.add_artist(FancyArrowPatch(start, end, transform=fig.transFigure, arrowstyle="-|>",
                                   mutation_scale=12, lw=1.2, color="0.25", **kw))


def draw(out=OUT):
    fig = Figure(figsize=(10, 3.4), dpi=110)  # no pyplot: no window, any backend
    width, gap, left = 0.168, 0.03, 0.02
    for k, (title, formula, note, pose) in enumerate(STAGES):
        x = left + k * (width + gap)
        draw_toy(fig.add_axes([x + 0.01, 0.58, width - 0.02, 0.36]), pose)
        fig.add_artist(FancyBboxPatch((x, 0.16), width, 0.4, boxstyle="round,pad=0.01",
                                      transform=fig.transFigure, fc="#eef3fa", ec="0.35", lw=1))
        fig.text(x + width / 2, 0.5, title, ha="center", fontsize=10, weight="bold")
        fig.text(x + width / 2, 0.37, formula, ha="center", va="center", fontsize=9)
        fig.text(x + width / 2, 0.22, note, ha="center", va="center", fontsize=8, color="0.3")
        if k:
            arrow(fig, (x - gap + 0.002, 0.36), (x - 0.002, 0.36))
    x2, x3 = left + 2 * (width + gap), left + 3 * (width + gap)  # the loop: t -> t - 1
    arrow(fig, (x3 + width / 2, 0.14), (x2 + width / 2, 0.14), connectionstyle="arc3,rad=-0.12")
    fig.text((x2 + x3 + width) / 2, 0.015, r"repeat with $t \leftarrow t-1$", ha="center",
             fontsize=8)
    fig.text(0.5, 0.965, "grey: model; red: the scan moved by the current pose", ha="center",
             fontsize=8, color="0.3")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    return out


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT)
    print(draw(parser.parse_args().out))
