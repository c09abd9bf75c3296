"""Plotting helpers for the course notebooks (matplotlib, plus a static meshcat scene).

Every ``plot_*`` helper takes an optional ``ax`` (or ``axes``) to draw on and returns what it drew
on, so notebooks can compose small figures; :func:`show` displays a figure inline and closes it.
Inputs may be torch tensors or numpy arrays; poses are ``(..., 4, 4)`` transforms
``[[R, t], [0, 1]]``, rotations are drawn as axis-angle vectors ``Log(R)`` (radians) and
translations in metres.

:func:`meshcat_html` builds a three.js scene with ``meshcat.Visualizer()`` and returns its
self-contained HTML (~0.9 MB: the viewer ships inside it). The visualizer spawns a zmq server
process that would outlive the kernel; the helper always stops it, even when building the scene
fails. The scene opens framed on the clouds: :func:`camera_placement` aims meshcat's camera at
their centre from a distance that fits them in its field of view (meshcat's default camera sits
metres away, which leaves a 15 cm object a few pixels wide). :func:`show_html` embeds the page in
an ``<iframe srcdoc=...>``, which works on rendered (static) notebook pages, unlike meshcat's live
viewer.
"""

import contextlib
import io
import os
import signal
import warnings

import matplotlib.pyplot as plt
import numpy as np
import torch

from .lie import so3_log

MODEL_COLOR = (0.6, 0.6, 0.6)
SOURCE_COLOR = (0.85, 0.2, 0.15)
MESHCAT_PALETTE = (SOURCE_COLOR, (0.15, 0.45, 0.85), (0.2, 0.65, 0.3), (0.9, 0.6, 0.1))
MESHCAT_FOV_DEG = 75.0   # vertical field of view of meshcat's default PerspectiveCamera (near 1 cm)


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


def _np(x, name, shape=None):
    arr = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    if shape is not None and (arr.ndim != len(shape) or any(
            want is not None and got != want for got, want in zip(arr.shape, shape))):
        want = "(" + ", ".join("N" if w is None else str(w) for w in shape) + ")"
        raise ValueError(f"'{name}' must have shape {want}, got {arr.shape}")
    return arr


def pose_coordinates(H):
    """Split poses into axis-angle rotation vectors and translations.

    Args:
        H: ``(n, 4, 4)`` (or ``(4, 4)``) transforms, tensor or array.
    Returns:
        ``(rotvec, trans)``: two ``(n, 3)`` numpy arrays, radians and metres.
    """
    H = torch.as_tensor(_np(H, "H")).to(torch.float64).reshape(-1, 4, 4)
    return so3_log(H[:, :3, :3]).numpy(), H[:, :3, 3].numpy()


def _axes3d(ax, figsize=(3, 3)):
    if ax is None:
        fig = plt.figure(figsize=figsize)
        ax = fig.add_subplot(projection="3d")
    return ax


def equal_axes(ax, points, pad=0.05):
    """Give a 3-D axis equal, cubic limits that contain ``points`` (``(..., 3)``) with a margin."""
    pts = _np(points, "points").reshape(-1, 3)
    lo, hi = pts.min(0), pts.max(0)
    centre, half = (lo + hi) / 2, max((hi - lo).max() / 2, 1e-6) * (1 + pad)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))


def _scatter3(ax, pts, **kw):
    ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], depthshade=False, **kw)


def plot_pose_cloud(H, axes=None, color=None, label=None, s=4, alpha=0.6, title=None,
                    limits=None):
    """Scatter a set of poses: rotation vectors (left, radians) and translations (right, metres).

    Call it several times with the same ``axes`` to overlay clouds (e.g. several diffusion times);
    each call refits equal, cubic limits around everything drawn so far by this function.

    Args:
        H: ``(n, 4, 4)`` poses.
        axes: two 3-D axes to draw on; a new ``(6, 3)``-inch figure when ``None``.
        color, label, s, alpha: passed to ``scatter``.
        title: figure title (suptitle).
        limits: optional ``(rot_half_width, trans_half_width)``: fixed cubes centred on 0 instead.
    Returns:
        the two axes.
    """
    rot, trans = pose_coordinates(H)
    if axes is None:
        fig = plt.figure(figsize=(6, 3))
        axes = (fig.add_subplot(1, 2, 1, projection="3d"), fig.add_subplot(1, 2, 2, projection="3d"))
    for ax, pts, name in zip(axes, (rot, trans), ("rotation Log(R) [rad]", "translation t [m]")):
        _scatter3(ax, pts, s=s, alpha=alpha, color=color, label=label)
        ax.minireg_points = np.concatenate([getattr(ax, "minireg_points", np.zeros((0, 3))), pts])
        equal_axes(ax, ax.minireg_points)
        ax.set_title(name)
        ax.tick_params(labelsize=6, pad=0)
    if limits is not None:
        for ax, half in zip(axes, limits):
            equal_axes(ax, np.array([[-half] * 3, [half] * 3]), pad=0)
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
    H = _np(H, "H").reshape(-1, 4, 4)
    ax = _axes3d(ax)
    for i, h in enumerate(H):
        o = h[:3, 3]
        for k, c in enumerate(("tab:red", "tab:green", "tab:blue")):
            e = o + scale * h[:3, k]
            ax.plot([o[0], e[0]], [o[1], e[1]], [o[2], e[2]], color=c, lw=lw, alpha=alpha)
        if labels is not None:
            ax.text(*o, labels[i], fontsize=6)
    ends = np.concatenate([H[:, :3, 3], H[:, :3, 3] + scale, H[:, :3, 3] - scale])
    equal_axes(ax, ends)
    ax.tick_params(labelsize=6, pad=0)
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
    src = _np(source, "source", (None, 3))
    mdl = _np(model, "model", (None, 3))
    if H is not None:
        h = _np(H, "H", (4, 4))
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
    poses = _np(poses, "poses").reshape(-1, 4, 4)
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
        y = _np(y, name).reshape(-1)
        x = np.arange(len(y)) if x is None else _np(x, name).reshape(-1)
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
    steps = np.arange(len(_np(first, "errors")))
    curves = {k: (steps, v) for k, v in errors.items()}
    ax = plot_curves(curves, ax=ax, xlabel="reverse steps taken", ylabel=ylabel, logy=logy,
                     title=title, marker="o")
    ax.set_xticks(steps)
    return ax


def _stop_server(window):
    """Close meshcat's zmq socket and kill its server process group, then reap it."""
    socket = getattr(window, "zmq_socket", None)
    if socket is not None:
        socket.close(linger=0)
    proc = getattr(window, "server_proc", None)
    if proc is None:
        return
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # meshcat starts it in its own session
        except (AttributeError, ProcessLookupError, PermissionError):
            proc.kill()
    proc.wait(timeout=10)
    for pipe in (proc.stdout, proc.stderr):
        if pipe is not None:
            pipe.close()


def camera_placement(points, elev=20, azim=-60, margin=1.15, min_distance=0.02):
    """Where meshcat's camera must sit to frame ``points``, seen like :func:`plot_alignment`.

    meshcat's camera orbits the origin of ``/Cameras/default``; the camera object
    ``/Cameras/default/rotated/<object>`` sits at its ``position`` property, an offset written in
    the ``rotated`` frame, which turns meshcat's z-up world into three.js' y-up
    (world ``(x, y, z)`` is rotated ``(x, z, -y)``). The orbit centre is the centre of the points'
    bounding box; the offset points along ``elev`` / ``azim`` (matplotlib's convention) and is the
    shortest one that puts every point inside the cone of half-angle ``atan(tan(fov / 2) / margin)``
    around the view axis (the vertical field of view bounds it; a page wider than tall shows more).

    Args:
        points: ``(N, 3)`` points, metres, world (z-up) frame; ``N >= 1``, all finite.
        elev, azim: viewing direction from the centre, degrees (``elev`` above the xy plane,
            ``azim`` from +x towards +y).
        margin: ``> 0``; above 1 it leaves room around the object (1.15: it spans ~87 % of the
            field of view).
        min_distance: ``> 0``, metres: the camera stays at least this far in front of every point
            (meshcat's near clipping plane is at 1 cm).
    Returns:
        ``(target, offset)``: two ``(3,)`` float64 arrays, metres: the translation of
        ``/Cameras/default`` (world frame) and the camera's ``position`` (rotated, y-up frame).
    """
    pts = _np(points, "points", (None, 3)).astype(np.float64)
    if not (margin > 0 and min_distance > 0):
        raise ValueError(f"'margin' and 'min_distance' must be > 0, "
                         f"got {margin} and {min_distance}")
    if len(pts) == 0 or not np.isfinite(pts).all():
        raise ValueError(f"'points' must be a non-empty set of finite points, got {len(pts)} points"
                         f" of which {int((~np.isfinite(pts).all(1)).sum())} are not finite")
    target = (pts.min(0) + pts.max(0)) / 2
    el, az = np.radians(elev), np.radians(azim)
    view = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])  # world, z-up
    along = (pts - target) @ view                                  # towards the camera
    across = np.linalg.norm(pts - target - along[:, None] * view, axis=1)
    tan_half = np.tan(np.radians(MESHCAT_FOV_DEG) / 2) / margin
    distance = max((along + across / tan_half).max(), along.max() + min_distance)
    offset = distance * np.array([view[0], view[2], -view[1]])                  # rotated, y-up
    return target, offset


def _frame_camera(vis, target, offset):
    """Send meshcat the two commands that place its camera (see :func:`camera_placement`)."""
    pose = np.eye(4)
    pose[:3, 3] = target
    vis["/Cameras/default"].set_transform(pose)
    vis["/Cameras/default/rotated/<object>"].set_property("position", offset.tolist())


def _colors(clouds, colors):
    """One ``(r, g, b)`` per cloud: those given, grey for ``"model"``, then unused palette ones."""
    given = {}
    for name, rgb in (colors or {}).items():
        if name not in clouds:
            raise ValueError(f"colors given for a cloud that does not exist: '{name}'; "
                             f"the clouds are {list(clouds)}")
        rgb = np.asarray(rgb, dtype=np.float64)
        if rgb.shape != (3,) or not ((rgb >= 0) & (rgb <= 1)).all():
            raise ValueError(f"the colour of cloud '{name}' must be 3 numbers in [0, 1], got {rgb}")
        given[name] = tuple(rgb.tolist())
    free = [c for c in MESHCAT_PALETTE if c not in given.values()] or list(MESHCAT_PALETTE)
    out, n_default = {}, 0
    for name in clouds:
        if name in given:
            out[name] = given[name]
        elif name == "model":
            out[name] = MODEL_COLOR
        else:
            out[name], n_default = free[n_default % len(free)], n_default + 1
    return out


def _cloud_arrays(clouds):
    """The clouds of :func:`meshcat_html` as finite ``(N, 3)`` float32 arrays, not all empty."""
    arrays = {}
    for name, pts in clouds.items():
        arrays[name] = _np(pts, name, (None, 3)).astype(np.float32)
        if not np.isfinite(arrays[name]).all():
            raise ValueError(f"cloud '{name}' has points that are not finite (NaN or inf)")
    if not any(len(a) for a in arrays.values()):
        raise ValueError(f"every cloud is empty ({list(clouds)}): there is nothing to show")
    return arrays


def meshcat_html(clouds, colors=None, point_size=0.004):
    """A static meshcat scene of named point clouds, as one self-contained HTML page.

    Starts ``meshcat.Visualizer()`` (its URL message is swallowed), adds each cloud, places the
    camera on all of them (:func:`camera_placement`), asks the server for ``static_html()`` and
    always stops the server process. Never calls ``get_image()`` or ``wait()``, which block without
    a browser.

    Args:
        clouds: ``{name: (N, 3)}`` finite points in metres (tensors or arrays), not all empty.
        colors: optional ``{name: (r, g, b)}`` in ``[0, 1]`` for some of the clouds. A cloud
            named ``"model"`` is grey by default; the others take, in order, the colours of
            ``MESHCAT_PALETTE`` (red first) that ``colors`` does not use.
        point_size: rendered point size, metres.
    Returns:
        the HTML page as a string.
    Raises:
        ValueError: naming a cloud of the wrong shape or with non-finite points, a colour that
            is not 3 numbers in ``[0, 1]`` or is given for a cloud that does not exist, or when
            every cloud is empty (all before any server starts).
    """
    with warnings.catch_warnings():  # meshcat 0.3.2 imports a deprecated zmq module
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.geometry as mg

    arrays, colors = _cloud_arrays(clouds), _colors(clouds, colors)
    target, offset = camera_placement(np.concatenate(list(arrays.values())))
    with contextlib.redirect_stdout(io.StringIO()):
        vis = meshcat.Visualizer()
    try:
        for name, pts in arrays.items():
            rgb = np.broadcast_to(np.asarray(colors[name], np.float32)[:, None], pts.T.shape)
            vis[name].set_object(mg.PointCloud(position=pts.T, color=np.ascontiguousarray(rgb),
                                               size=point_size))
        _frame_camera(vis, target, offset)
        return vis.static_html()
    finally:
        _stop_server(vis.window)


def show_html(html, height=360):
    """Display an HTML page (e.g. from :func:`meshcat_html`) inline in an ``<iframe srcdoc=...>``."""
    from IPython.display import HTML, display

    srcdoc = html.replace("&", "&amp;").replace('"', "&quot;")  # all an attribute value needs
    frame = (f'<div><iframe srcdoc="{srcdoc}" '
             f'style="width: 100%; height: {int(height)}px; border: none"></iframe></div>')
    display(HTML(frame))
