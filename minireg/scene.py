"""Static meshcat scenes: named point clouds, or a source cloud moving along a pose trajectory.

Each helper builds a three.js scene with ``meshcat.Visualizer()`` and returns its self-contained
HTML (~0.9 MB: the viewer ships inside it). The visualizer spawns a zmq server process that would
outlive the kernel; the helpers always stop it, even when building the scene fails. A scene opens
framed on its clouds: :func:`camera_placement` puts meshcat's camera where they fill the height
or the width of a ``MESHCAT_ASPECT`` page, up to a margin (meshcat's default camera sits metres
away, which leaves a 15 cm object a few pixels wide), and every scene hides meshcat's grid and
axes (a 20 m grid and 0.5 m axes, drawn across a 15 cm object) and paints its sky-blue gradient
white (:func:`_plain_view`). :func:`meshcat_trajectory_html` adds a meshcat ``Animation``: the
page replays it on load, and meshcat's control panel (top right, "Animations") has play / pause /
reset and a time slider. :func:`show_html` embeds a page in an ``<iframe srcdoc=...>``, which
works on rendered (static) notebook pages, unlike meshcat's live viewer. :func:`as_numpy` turns
tensors or array-likes into checked numpy arrays (``minireg.viz`` uses it too).
"""

import contextlib
import io
import os
import signal
import warnings

import numpy as np
import torch

from .lie_checks import check_se3

MODEL_COLOR = (0.6, 0.6, 0.6)
SOURCE_COLOR = (0.85, 0.2, 0.15)
MESHCAT_PALETTE = (SOURCE_COLOR, (0.15, 0.45, 0.85), (0.2, 0.65, 0.3), (0.9, 0.6, 0.1))
MESHCAT_FOV_DEG = 75.0   # vertical field of view of meshcat's default PerspectiveCamera (near 1 cm)
MESHCAT_ASPECT = 800 / 360   # width / height of the view a scene is framed for (the screenshots')
WHITE = (1.0, 1.0, 1.0)


def as_numpy(x, name, shape=None):
    """``x`` (tensor or array-like) as a numpy array; ``ValueError`` naming ``name`` if ``shape``
    (a tuple, ``None`` entries free) does not match."""
    arr = x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    if shape is not None and (arr.ndim != len(shape) or any(
            want is not None and got != want for got, want in zip(arr.shape, shape))):
        want = "(" + ", ".join("N" if w is None else str(w) for w in shape) + ")"
        raise ValueError(f"'{name}' must have shape {want}, got {arr.shape}")
    return arr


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


def camera_placement(points, elev=20, azim=-60, margin=1.1, min_distance=0.02,
                     aspect=MESHCAT_ASPECT):
    """Where meshcat's camera must sit to frame ``points``, seen like ``viz.plot_alignment``.

    The camera looks at ``target`` from ``target`` plus an offset; meshcat's camera object
    ``/Cameras/default/rotated/<object>`` takes the offset as its ``position`` property, written in
    the ``rotated`` frame, which turns meshcat's z-up world into three.js' y-up
    (world ``(x, y, z)`` is rotated ``(x, z, -y)``); the scenes move their drawing by ``-target``
    (:func:`_frame_camera`). The offset points along ``elev`` / ``azim``
    (matplotlib's convention). The camera is the nearest one, looking that way, that sees every
    point inside the view's pyramid shrunk by ``margin``: vertical half-angle
    ``atan(tan(fov / 2) / margin)``, horizontal ``atan(aspect tan(fov / 2) / margin)``, the
    screen's vertical being world +z as the orbit controls keep it. In perspective, the object
    touches both edges of the tighter direction (so it spans ``1 / margin`` of the view's width
    or height) and is centred in the other; the orbit centre lies on the view axis, at the depth
    of the middle of the points. Looking straight down or up, where the screen's vertical is
    undefined, the centre is that of the points' bounding box and the vertical bound is used all
    round.

    Args:
        points: ``(N, 3)`` points, metres, world (z-up) frame; ``N >= 1``, all finite.
        elev, azim: viewing direction from the centre, degrees (``elev`` above the xy plane,
            ``azim`` from +x towards +y).
        margin: ``> 0``; above 1 it leaves room around the object (1.1: it spans ~91 % of the
            view's width or height, the points' own size aside).
        min_distance: ``> 0``, metres: the camera stays at least this far in front of every point
            (meshcat's near clipping plane is at 1 cm).
        aspect: ``> 0``, width / height of the view framed; a narrower page crops the sides.
    Returns:
        ``(target, offset)``: two ``(3,)`` float64 arrays, metres: the point looked at and
        orbited around (world frame) and the camera's ``position`` relative to it (rotated, y-up
        frame).
    """
    pts = as_numpy(points, "points", (None, 3)).astype(np.float64)
    if not (margin > 0 and min_distance > 0 and aspect > 0):
        raise ValueError(f"'margin', 'min_distance' and 'aspect' must be > 0, "
                         f"got {margin}, {min_distance} and {aspect}")
    if len(pts) == 0 or not np.isfinite(pts).all():
        raise ValueError(f"'points' must be a non-empty set of finite points, got {len(pts)} points"
                         f" of which {int((~np.isfinite(pts).all(1)).sum())} are not finite")
    el, az = np.radians(elev), np.radians(azim)
    view = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])  # world, z-up
    tan_v = np.tan(np.radians(MESHCAT_FOV_DEG) / 2) / margin      # tan of the vertical half-angle
    up = np.array([0.0, 0.0, 1.0]) - view[2] * view               # the screen's vertical
    if np.linalg.norm(up) < 1e-9:                                  # looking along z
        target = (pts.min(0) + pts.max(0)) / 2
        along = (pts - target) @ view                              # towards the camera
        across = np.linalg.norm(pts - target - along[:, None] * view, axis=1)
        distance = max((along + across / tan_v).max(), along.max() + min_distance)
    else:
        up /= np.linalg.norm(up)
        screen = np.stack([np.cross(up, view), up, view])          # (3, 3) rows: right, up, view
        h, v, w = (pts @ screen.T).T                               # (N,) each, the view's axes
        centre, depths = [], []               # the camera's right and up coordinates; its w
        for x, tan in ((h, aspect * tan_v), (v, tan_v)):
            hi, lo = (w + x / tan).max(), (w - x / tan).max()      # |x - x_c| <= tan (w_c - w)
            centre.append(tan * (hi - lo) / 2)
            depths.append((hi + lo) / 2)                           # nearest w_c, both tight
        middle = (w.min() + w.max()) / 2
        distance = max(*depths, w.max() + min_distance) - middle
        target = screen.T @ np.array([*centre, middle])
    offset = distance * np.array([view[0], view[2], -view[1]])                  # rotated, y-up
    return target, offset


def _plain_view(vis):
    """Hide meshcat's grid and axes and turn its background gradient white."""
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    for key in ("top_color", "bottom_color"):
        vis["/Background"].set_property(key, list(WHITE))


def _frame_camera(vis, target, offset):
    """Place meshcat's camera (see :func:`camera_placement`) on a plain view (:func:`_plain_view`).

    meshcat's orbit controls aim the camera at the world origin (three.js' ``lookAt`` takes a
    world point), wherever ``/Cameras/default`` is moved, so the drawing (``/meshcat``) is moved
    by ``-target`` instead: the camera then looks at ``target`` and orbits around it.
    """
    _plain_view(vis)
    shift = np.eye(4)
    shift[:3, 3] = -np.asarray(target, dtype=np.float64)
    vis.set_transform(shift)                                       # /meshcat, parent of the clouds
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
        arrays[name] = as_numpy(pts, name, (None, 3)).astype(np.float32)
        if not np.isfinite(arrays[name]).all():
            raise ValueError(f"cloud '{name}' has points that are not finite (NaN or inf)")
    if not any(len(a) for a in arrays.values()):
        raise ValueError(f"every cloud is empty ({list(clouds)}): there is nothing to show")
    return arrays


def _meshcat():
    """The ``meshcat`` and ``meshcat.geometry`` modules (imported quietly, on first use)."""
    with warnings.catch_warnings():  # meshcat 0.3.2 imports a deprecated zmq module
        warnings.simplefilter("ignore", DeprecationWarning)
        import meshcat
        import meshcat.geometry as mg
    return meshcat, mg


@contextlib.contextmanager
def _visualizer():
    """A fresh ``meshcat.Visualizer()`` (its URL message swallowed) whose server always stops."""
    meshcat, _ = _meshcat()
    with contextlib.redirect_stdout(io.StringIO()):
        vis = meshcat.Visualizer()
    try:
        yield vis
    finally:
        _stop_server(vis.window)


def _add_clouds(vis, arrays, colors, point_size):
    """``set_object`` one ``PointCloud`` per named ``(N, 3)`` array, in one colour each."""
    _, mg = _meshcat()
    for name, pts in arrays.items():
        rgb = np.broadcast_to(np.asarray(colors[name], np.float32)[:, None], pts.T.shape)
        vis[name].set_object(mg.PointCloud(position=pts.T, color=np.ascontiguousarray(rgb),
                                           size=point_size))


def meshcat_html(clouds, colors=None, point_size=0.004):
    """A static meshcat scene of named point clouds, as one self-contained HTML page.

    Starts ``meshcat.Visualizer()``, adds each cloud, hides the grid and axes on a white
    background and places the camera on all of them (:func:`camera_placement`), asks the server
    for ``static_html()`` and always stops the server process. Never calls ``get_image()`` or
    ``wait()``, which block without a browser.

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
    arrays, colors = _cloud_arrays(clouds), _colors(clouds, colors)
    target, offset = camera_placement(np.concatenate(list(arrays.values())))
    with _visualizer() as vis:
        _add_clouds(vis, arrays, colors, point_size)
        _frame_camera(vis, target, offset)
        return vis.static_html()


def _trajectory_poses(poses):
    """``poses`` as a ``(K, 4, 4)`` float64 array of valid rigid transforms, ``K >= 2``."""
    H = as_numpy(poses, "poses", (None, 4, 4)).astype(np.float64)
    if len(H) < 2:
        raise ValueError(f"'poses' must hold at least 2 poses to animate, got {len(H)}")
    check_se3(torch.from_numpy(H), name="poses")
    return H


def _source_at_poses(source, poses):
    """``(K * N, 3)``: the ``(N, 3)`` source moved by every ``(K, 4, 4)`` pose."""
    return (np.einsum("kij,nj->kni", poses[:, :3, :3], source) + poses[:, None, :3, 3]).reshape(-1, 3)


def _trajectory_animation(vis, poses, seconds_per_pose, loop):
    """A meshcat ``Animation`` of ``vis["source"]``: keyframe ``k`` at ``k * seconds_per_pose``
    seconds; when looping, the last pose is held for one more step before the loop restarts."""
    import meshcat.animation as ma

    anim = ma.Animation(default_framerate=1.0 / seconds_per_pose)
    for frame, H in enumerate(list(poses) + ([poses[-1]] if loop else [])):
        anim.at_frame(vis, frame)["source"].set_transform(H)
    return anim


def meshcat_trajectory_html(source, model, poses, seconds_per_pose=0.5, loop=True, colors=None,
                            point_size=0.004):
    """A meshcat scene in which the source cloud moves along ``poses``, next to the model.

    The model (``"model"``, grey) stays still; the source (``"source"``, red) is drawn at
    ``/meshcat/source``, whose transform is animated: keyframe ``k`` is ``poses[k]`` at
    ``k * seconds_per_pose`` seconds, and three.js interpolates in between (positions linearly,
    rotations by slerp: not the screw motion of ``lie.se3_interpolate``, which coincides with it
    only when the steps are small). The page starts at ``poses[0]`` and plays once on load, or
    for ever when ``loop`` (holding the last pose one step before restarting); meshcat's
    "Animations" panel has play / pause / reset and a time slider in seconds. The camera frames the
    model and the source at every pose, on the plain view of :func:`meshcat_html`. The server
    always stops, as in :func:`meshcat_html`.

    Args:
        source: ``(N, 3)`` finite source points, metres, ``N >= 1``.
        model: ``(M, 3)`` finite model points, metres (may be empty).
        poses: ``(K, 4, 4)`` rigid transforms applied to the source (``T_model_from_source``
            along e.g. a forward or reverse trajectory), ``K >= 2``.
        seconds_per_pose: ``> 0``, the time between two keyframes.
        loop: replay for ever (``True``) or once.
        colors: optional ``{"model" | "source": (r, g, b)}`` in ``[0, 1]``.
        point_size: rendered point size, metres.
    Returns:
        the HTML page as a string.
    Raises:
        ValueError: naming ``source``, ``model`` or ``poses`` when the shape is wrong, a point is
            not finite, the source is empty, there are fewer than 2 poses or one is not a rigid
            transform (its index named), or naming a bad colour or ``seconds_per_pose``; all
            before any server starts.
    """
    clouds = {"model": model, "source": source}
    arrays, colors = _cloud_arrays(clouds), _colors(clouds, colors)
    if len(arrays["source"]) == 0:
        raise ValueError("'source' is empty: there is nothing to move along the poses")
    H = _trajectory_poses(poses)
    if not seconds_per_pose > 0:
        raise ValueError(f"'seconds_per_pose' must be > 0, got {seconds_per_pose}")
    moved = _source_at_poses(arrays["source"].astype(np.float64), H)
    target, offset = camera_placement(np.concatenate([arrays["model"], moved]))
    with _visualizer() as vis:
        _add_clouds(vis, arrays, colors, point_size)
        vis["source"].set_transform(H[0])
        _frame_camera(vis, target, offset)
        vis.set_animation(_trajectory_animation(vis, H, seconds_per_pose, loop), play=True,
                          repetitions=float("inf") if loop else 1)
        return vis.static_html()


def show_html(html, height=360):
    """Display an HTML page (e.g. from :func:`meshcat_html`) inline in an ``<iframe srcdoc=...>``."""
    from IPython.display import HTML, display

    srcdoc = html.replace("&", "&amp;").replace('"', "&quot;")  # all an attribute value needs
    frame = (f'<div><iframe srcdoc="{srcdoc}" '
             f'style="width: 100%; height: {int(height)}px; border: none"></iframe></div>')
    display(HTML(frame))
