"""Draw the paper's Fig. 1, the graphical model of SE(3) diffusion registration, into
docs/img/graphical_model.png, each arrow labelled with the equation it stands for.

Usage: `python scripts/draw_graphical_model.py [--out PATH]`; matplotlib only, ~1 s.

The chain of poses runs H_0 -> ... -> H_T. The forward process (dashed, top) jumps from H_0 to
any H_t in closed form (Eq. 5-6, towards the identity). The reverse process (solid, bottom) steps
H_t -> H_{t-1} with the posterior (Eq. 8 sampled, Eq. 9; Eq. 12 deterministic), whose H_0 comes
from the surrogate f_theta applied to the moved scan H_t X and the model M (Eq. 11): the two
observed clouds (shaded) feed every reverse step. Eq. 7 bounds the likelihood by the KLs of the
steps, and Eq. 13 is the loss they reduce to.
"""

import argparse
from pathlib import Path

from matplotlib.figure import Figure
from matplotlib.patches import Circle, FancyArrowPatch

OUT = Path(__file__).resolve().parents[1] / "docs" / "img" / "graphical_model.png"
NODES = {"H_0": 0.8, "H_{t-1}": 3.6, "H_t": 6.0, "H_T = I": 9.0}  # x on one row, data units
Y, R = 2.4, 0.42  # the chain's height and the node radius


def node(ax, x, y, label, observed=False):
    ax.add_patch(Circle((x, y), R, fc="0.82" if observed else "white", ec="0.2", lw=1.3))
    ax.text(x, y, f"${label}$", ha="center", va="center", fontsize=12)


def arrow(ax, start, end, rad=0.0, dashed=False, color="0.2", lw=1.3, shrink=19):
    ax.add_patch(FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=14, lw=lw,
                                 color=color, connectionstyle=f"arc3,rad={rad}", shrinkA=shrink,
                                 shrinkB=shrink, linestyle="--" if dashed else "-"))


def draw(out=OUT):
    fig = Figure(figsize=(9, 4.2), dpi=110)  # no pyplot: no window, any backend
    ax = fig.add_axes([0, 0, 1, 0.9])
    ax.set(xlim=(0, 10), ylim=(0, 4.2), aspect="equal")
    ax.axis("off")
    for label, x in NODES.items():
        node(ax, x, Y, label)
    for a, b in (("H_0", "H_{t-1}"), ("H_t", "H_T = I")):
        ax.text((NODES[a] + NODES[b]) / 2, Y, r"$\cdots$", ha="center", va="center", fontsize=14)
    h0, hm, ht = ((NODES[k], Y) for k in ("H_0", "H_{t-1}", "H_t"))
    arrow(ax, h0, ht, rad=-0.3, dashed=True)
    ax.text(3.4, 3.5, r"forward $q(H_t \mid H_0)$, towards the identity: Eq. 5-6", ha="center",
            fontsize=9)
    arrow(ax, ht, hm, rad=-0.55)
    ax.text(5.2, 1.3, r"reverse $p_\theta(H_{t-1} \mid H_t)$: Eq. 8-9 (sampled), 12", ha="left",
            fontsize=9)
    mid = ((NODES["H_{t-1}"] + NODES["H_t"]) / 2, 1.72)  # where the surrogate enters the step
    for x, label in ((3.0, "X"), (6.6, "M")):
        node(ax, x, 0.55, label, observed=True)
        arrow(ax, (x, 0.55), mid, color="0.45", lw=1.0, shrink=15)
    ax.text(4.8, 0.55, r"$\hat H_0 = f_\theta(H_t X, M)\,H_t$" "\n" "Eq. 11", ha="center",
            va="center", fontsize=9)
    fig.text(0.5, 0.95, "Fig. 1: the graphical model of SE(3) diffusion registration",
             ha="center", fontsize=11, weight="bold")
    fig.text(0.5, 0.015, "Eq. 7: the VLB sums the KLs of the reverse steps against the forward "
             "posteriors; Eq. 13: the L1 point loss it reduces to. Shaded: observed.",
             ha="center", fontsize=8, color="0.3")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    print(draw(ap.parse_args().out))
