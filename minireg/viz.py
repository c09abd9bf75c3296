"""Plotting helpers for the course notebooks (matplotlib; meshcat scenes from ``minireg.scene``).

Every ``plot_*`` helper takes an optional ``ax`` (or ``axes``) to draw on and returns what it drew
on, so notebooks can compose small figures; :func:`show` displays a figure inline and closes it.
Inputs may be torch tensors or numpy arrays; poses are ``(..., 4, 4)`` transforms
``[[R, t], [0, 1]]``, rotations are drawn as axis-angle vectors ``Log(R)`` (radians) and
translations in metres.

The static meshcat scenes (:func:`~minireg.scene.meshcat_html`,
:func:`~minireg.scene.meshcat_trajectory_html`, :func:`~minireg.scene.show_html`,
:func:`~minireg.scene.camera_placement`) and the colours ``MODEL_COLOR`` / ``SOURCE_COLOR`` live in
:mod:`minireg.scene`: import them from there.
"""

import matplotlib.pyplot as plt
import numpy as np
import torch

from .lie import so3_log
from .scene import MODEL_COLOR, SOURCE_COLOR, as_numpy

__all__ = ["equal_axes", "plot_alignment", "plot_alignment_steps", "plot_curves",
           "plot_error_vs_step", "plot_frames", "plot_pose_cloud", "pose_coordinates", "setup",
           "show"]


def setup(dpi=100, fontsize=8):
    """Small, legible figures for notebooks: sets matplotlib's ``rcParams`` (call after
    ``%matplotlib``). No text below 8 pt, whatever ``fontsize`` asks for."""
    fontsize = max(fontsize, 8)
    plt.rcParams.update({"figure.dpi": dpi, "savefig.dpi": dpi, "font.size": fontsize,
                         "axes.titlesize": fontsize + 1, "legend.fontsize": fontsize,
                         "figure.autolayout": True})


def show(fig):
    """Display ``fig`` inline when running under IPython, then close it (no duplicate output)."""
    try:
        from IPython import get_ipython
        from IPython.display import display
    except ImportError:  # plain Python without IPython: nothing to display on
        get_ipython = None
    if get_ipython is not None and get_ipython() is not None:
        display(fig)
    plt.close(fig)


def pose_coordinates(H):
    """Split poses into axis-angle rotation vectors and translations.

    Args:
        H: ``(n, 4, 4)`` (or ``(4, 4)``) transforms, tensor or array.
    Returns:
        ``(rotvec, trans)``: two ``(n, 3)`` numpy arrays, radians and metres.
    """
    H = torch.as_tensor(as_numpy(H, "H")).to(torch.float64).reshape(-1, 4, 4)
    return so3_log(H[:, :3, :3]).numpy(), H[:, :3, 3].numpy()


def _axes3d(ax, figsize=(3, 3)):
    if ax is None:
        fig = plt.figure(figsize=figsize)
        ax = fig.add_subplot(projection="3d")
    return ax


def equal_axes(ax, points, pad=0.05):
    """Give a 3-D axis equal, cubic limits that contain ``points`` (``(..., 3)``) with a margin."""
    pts = as_numpy(points, "points").reshape(-1, 3)
    lo, hi = pts.min(0), pts.max(0)
    centre, half = (lo + hi) / 2, max((hi - lo).max() / 2, 1e-6) * (1 + pad)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))


def _scatter3(ax, pts, **kw):
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], depthshade=False, **kw)


def plot_pose_cloud(H, axes=None, color=None, label=None, s=4, alpha=0.6, title=None,
                    limits=None, centre=None):
    """Scatter a set of poses: rotation vectors (left, radians) and translations (right, metres).

    Call it several times with the same ``axes`` to overlay clouds (e.g. several diffusion times);
    each call refits equal, cubic limits around everything drawn so far by this function.

    Args:
        H: ``(n, 4, 4)`` poses.
        axes: two 3-D axes to draw on; a new ``(6, 3)``-inch figure when ``None``.
        color, label, s, alpha: passed to ``scatter``.
        title: figure title (suptitle).
        limits: optional ``(rot_half_width, trans_half_width)``: fixed cubes centred on 0 instead.
        centre: optional ``(4, 4)`` pose: with ``limits``, the cubes are centred on its rotation
            vector and translation instead of 0 (e.g. to compare spreads around moving means).
    Returns:
        the two axes.
    """
    if centre is not None and limits is None:
        raise ValueError("'centre' places the fixed cubes of 'limits': give 'limits' too")
    middles = np.zeros((2, 3)) if centre is None else np.concatenate(
        pose_coordinates(as_numpy(centre, "centre", (4, 4))))
    rot, trans = pose_coordinates(H)
    if axes is None:
        fig = plt.figure(figsize=(6, 3))
        axes = (fig.add_subplot(1, 2, 1, projection="3d"), fig.add_subplot(1, 2, 2, projection="3d"))
    for ax, pts, name in zip(axes, (rot, trans), ("rotation Log(R) [rad]", "translation t [m]")):
        _scatter3(ax, pts, s=s, alpha=alpha, color=color, label=label)
        ax.minireg_points = np.concatenate([getattr(ax, "minireg_points", np.zeros((0, 3))), pts])
        equal_axes(ax, ax.minireg_points)
        ax.set_title(name)
        ax.tick_params(labelsize=8, pad=0)
    if limits is not None:
        for ax, half, middle in zip(axes, limits, middles):
            equal_axes(ax, middle + np.array([[-half] * 3, [half] * 3]), pad=0)
    if title:
        axes[0].figure.suptitle(title)
    return axes


def plot_frames(H, ax=None, scale=0.05, lw=1.5, alpha=1.0, labels=None):
    """Draw each pose as a coordinate triad (x red, y green, z blue) at its translation.

    Args:
        H: ``(n, 4, 4)`` poses.
        ax: a 3-D axis; a new ``(3, 3)``-inch figure when ``None``.
        scale: axis length, metres.
        labels: optional ``n`` strings written at the origins.
    Returns:
        the axis.
    """
    H = as_numpy(H, "H").reshape(-1, 4, 4)
    ax = _axes3d(ax)
    for i, h in enumerate(H):
        o = h[:3, 3]
        for k, c in enumerate(("tab:red", "tab:green", "tab:blue")):
            e = o + scale * h[:3, k]
            ax.plot([o[0], e[0]], [o[1], e[1]], [o[2], e[2]], color=c, lw=lw, alpha=alpha)
        if labels is not None:
            ax.text(*o, labels[i], fontsize=8)
    ends = np.concatenate([H[:, :3, 3], H[:, :3, 3] + scale, H[:, :3, 3] - scale])
    equal_axes(ax, ends)
    ax.tick_params(labelsize=8, pad=0)
    return ax


def plot_alignment(source, model, H=None, ax=None, title=None, s=1.0, elev=20, azim=-60):
    """3-D scatter of the model cloud (grey) and the source moved by ``H`` (red).

    Args:
        source: ``(N, 3)`` source points, metres.
        model: ``(M, 3)`` model points, metres.
        H: optional ``(4, 4)`` pose applied to ``source`` (``T_model_from_source``).
        ax: a 3-D axis; a new ``(3, 3)``-inch figure when ``None``.
    Returns:
        the axis.
    """
    src = as_numpy(source, "source", (None, 3))
    mdl = as_numpy(model, "model", (None, 3))
    if H is not None:
        h = as_numpy(H, "H", (4, 4))
        src = src @ h[:3, :3].T + h[:3, 3]
    ax = _axes3d(ax)
    _scatter3(ax, mdl, s=s, color=MODEL_COLOR, alpha=0.5, label="model")
    _scatter3(ax, src, s=s, color=SOURCE_COLOR, label="source")
    equal_axes(ax, np.concatenate([src, mdl]))
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    if title:
        ax.set_title(title)
    return ax


def plot_alignment_steps(source, model, poses, titles=None, size=1.8, s=0.6):
    """One compact row of :func:`plot_alignment` panels, e.g. along a reverse trajectory.

    Args:
        source: ``(N, 3)``; model: ``(M, 3)``.
        poses: ``(K, 4, 4)`` poses, one panel each.
        titles: optional ``K`` panel titles.
        size: inches per panel.
    Returns:
        the figure.
    """
    poses = as_numpy(poses, "poses").reshape(-1, 4, 4)
    fig = plt.figure(figsize=(size * len(poses), size))
    for k, h in enumerate(poses):
        ax = fig.add_subplot(1, len(poses), k + 1, projection="3d")
        plot_alignment(source, model, h, ax=ax, s=s, title=None if titles is None else titles[k])
    return fig


def plot_curves(curves, ax=None, xlabel="", ylabel="", logy=False, title=None, marker=None,
                figsize=(4, 2.6)):
    """Line plot of named curves (schedules, errors vs step, ...).

    Args:
        curves: ``{name: y}`` or ``{name: (x, y)}``, 1-D sequences.
        ax: a 2-D axis; a new figure when ``None``.
        logy: logarithmic y axis.
    Returns:
        the axis.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=figsize)
    for name, c in curves.items():
        x, y = c if isinstance(c, tuple) else (None, c)
        y = as_numpy(y, name).reshape(-1)
        x = np.arange(len(y)) if x is None else as_numpy(x, name).reshape(-1)
        ax.plot(x, y, label=name, marker=marker, ms=3)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    if len(curves) > 1:
        ax.legend()
    ax.grid(alpha=0.3)
    return ax


def plot_error_vs_step(errors, ax=None, ylabel="error", logy=True, title=None):
    """Errors along a reverse trajectory: ``{name: (S + 1,)}``, index 0 being the start ``H_T``."""
    first = next(iter(errors.values()))
    steps = np.arange(len(as_numpy(first, "errors")))
    curves = {k: (steps, v) for k, v in errors.items()}
    ax = plot_curves(curves, ax=ax, xlabel="reverse steps taken", ylabel=ylabel, logy=logy,
                     title=title, marker="o")
    ax.set_xticks(steps)
    return ax
