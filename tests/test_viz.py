import os

os.environ.setdefault("MPLBACKEND", "Agg")

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest
import torch

from minireg import scene, viz
from minireg.lie import so3_log
from minireg.schedules import cosine_schedule, linear_schedule


def _meshcat_children():
    """Live meshcat server processes whose parent is this test process (Linux /proc)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
        except (FileNotFoundError, ProcessLookupError, PermissionError, IndexError):
            continue
        if ppid == os.getpid() and "meshcat" in cmd:
            found.append(int(pid))
    return found


def test_pose_coordinates_are_rotvecs_and_translations(random_poses):
    H = random_poses()
    rot, trans = viz.pose_coordinates(H)
    assert rot.shape == trans.shape == (20, 3)
    np.testing.assert_allclose(rot, so3_log(H[:, :3, :3].double()).numpy(), atol=1e-6)
    np.testing.assert_allclose(trans, H[:, :3, 3].numpy(), atol=1e-7)


def test_pose_and_frame_plots_build_headless(random_poses):
    viz.setup()
    H = random_poses()
    axes = viz.plot_pose_cloud(H, label="a", title="clouds")
    viz.plot_pose_cloud(random_poses(seed=1), axes=axes, color="k", limits=(3.2, 0.2))
    assert len(axes) == 2 and len(axes[0].collections) == 2
    assert axes[0].get_xlim() == pytest.approx((-3.2, 3.2))
    ax = viz.plot_frames(H[:5].numpy(), scale=0.02, labels=list("abcde"))
    assert len(ax.lines) == 15  # three axes per frame
    plt.close("all")


def test_alignment_plots_build_headless(random_poses):
    g = torch.Generator().manual_seed(2)
    src, mdl = 0.05 * torch.randn(100, 3, generator=g), 0.05 * torch.randn(200, 3, generator=g)
    ax = viz.plot_alignment(src, mdl, random_poses(1)[0], title="pair")
    assert len(ax.collections) == 2
    fig = viz.plot_alignment_steps(src, mdl, random_poses(4), titles=list("abcd"))
    assert len(fig.axes) == 4
    with pytest.raises(ValueError, match="'source'"):
        viz.plot_alignment(torch.zeros(5, 2), mdl)
    viz.show(fig)  # closes it outside IPython
    assert not plt.fignum_exists(fig.number)
    plt.close("all")


def test_curves_and_error_plots():
    s1, s2 = linear_schedule(100), cosine_schedule(100)
    ax = viz.plot_curves({"linear": s1.alphas_cumprod, "cosine": (np.arange(101), s2.alphas_cumprod)},
                         xlabel="t", ylabel="alpha_bar")
    assert len(ax.lines) == 2 and ax.get_legend() is not None
    ax = viz.plot_error_vs_step({"rot": [1.0, 0.1, 1e-3], "trans": np.array([0.5, 0.05, 1e-4])})
    assert ax.get_yscale() == "log" and list(ax.get_xticks()) == [0, 1, 2]
    plt.close("all")


def test_meshcat_html_is_self_contained_and_leaves_no_server():
    g = torch.Generator().manual_seed(3)
    page = scene.meshcat_html({"model": torch.randn(50, 3, generator=g),
                             "source": np.random.default_rng(0).normal(size=(30, 3))},
                            colors={"source": (1.0, 0.0, 0.0)})
    assert page.lstrip().lower().startswith("<!doctype html") or "<html" in page[:500].lower()
    assert len(page) > 100_000  # the viewer is bundled: works offline
    assert "127.0.0.1" not in page and "localhost:" not in page
    assert _meshcat_children() == []


def test_meshcat_server_is_stopped_when_building_the_scene_fails(monkeypatch):
    import meshcat.geometry as mg

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(mg, "PointCloud", broken)
    with pytest.raises(RuntimeError, match="boom"):
        scene.meshcat_html({"a": np.zeros((4, 3))})
    assert _meshcat_children() == []
    with pytest.raises(ValueError, match="'bad'"):  # validated before any server starts
        scene.meshcat_html({"bad": np.zeros((4, 2))})


def test_show_html_wraps_the_page_in_an_iframe(monkeypatch):
    shown = []
    monkeypatch.setattr("IPython.display.display", lambda obj: shown.append(obj))
    scene.show_html('<html><body title="a&b">x</body></html>', height=200)
    frame = shown[0].data
    assert frame.startswith("<div><iframe srcdoc=") and "height: 200px" in frame
    assert "&quot;a&amp;b&quot;" in frame


def _page_commands(page):
    """The meshcat commands a static page replays when it loads (base64 msgpack blobs)."""
    import base64
    import re

    import umsgpack

    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", page)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def _camera_world(target, offset):
    """World position of meshcat's camera: the target moved by the rotated offset."""
    rot_x_90 = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # the 'rotated' node, y-up -> z-up
    return target + rot_x_90 @ offset


def _screen_tangents(pts, target, offset):
    """``(horizontal, vertical)`` tangents of the points' angles off the view axis, ``(N,)``
    each, for the camera of :func:`scene.camera_placement` (screen vertical: world +z, as meshcat's
    orbit controls keep it)."""
    cam = _camera_world(target, offset)
    axis = (target - cam) / np.linalg.norm(target - cam)
    up = np.array([0.0, 0, 1]) - axis[2] * axis
    up /= np.linalg.norm(up)
    right = np.cross(axis, up)
    depth = (pts - cam) @ axis
    return ((pts - cam) @ right) / depth, ((pts - cam) @ up) / depth


def test_camera_placement_fits_the_points_in_the_view():
    pts = np.random.default_rng(4).uniform([-0.05, 0.10, 0.30], [0.10, 0.20, 0.35], (400, 3))
    tan_v = np.tan(np.radians(scene.MESHCAT_FOV_DEG) / 2)
    for margin, aspect in ((1.1, scene.MESHCAT_ASPECT), (2.0, scene.MESHCAT_ASPECT), (1.1, 0.5)):
        target, offset = scene.camera_placement(pts, margin=margin, aspect=aspect)
        h, v = _screen_tangents(pts, target, offset)
        ends = {"h": (h.max() / (aspect * tan_v), -h.min() / (aspect * tan_v)),
                "v": (v.max() / tan_v, -v.min() / tan_v)}
        tight = max(ends, key=lambda k: max(ends[k]))
        assert max(ends[tight]) == pytest.approx(1 / margin)   # every point in view ...
        assert min(ends[tight]) == pytest.approx(1 / margin)   # ... touching both edges
        dist = np.linalg.norm(pts - _camera_world(target, offset), axis=1)
        assert dist.min() > 0.02                    # beyond the near plane
    wide = np.array([[-0.1, 0.0, 0.0], [0.1, 0.0, 0.0]])    # across the screen seen from -y
    near = [np.linalg.norm(scene.camera_placement(wide, elev=0, azim=-90, aspect=a)[1])
            for a in (1.0, 2.0)]
    assert near[1] == pytest.approx(near[0] / 2)   # twice as wide a page: half the distance


def test_camera_placement_looks_from_elev_and_azim():
    pts = np.array([[-0.1, 0, 0], [0.1, 0, 0]])
    for elev, azim, world_dir in [(0, 90, [0, 1, 0]), (90, 0, [0, 0, 1]), (0, -90, [0, -1, 0])]:
        target, offset = scene.camera_placement(pts, elev=elev, azim=azim)
        cam = _camera_world(target, offset)
        np.testing.assert_allclose(cam / np.linalg.norm(cam), world_dir, atol=1e-12)
    _, offset = scene.camera_placement(pts, elev=0, azim=0)  # looking along the segment
    np.testing.assert_allclose(offset, [0.1 + 0.02, 0, 0])  # min_distance beyond its near end
    target, offset = scene.camera_placement(np.array([[0.0, 0.0, 1.0]]), min_distance=0.05)
    np.testing.assert_allclose(target, [0, 0, 1], atol=1e-12)
    assert np.linalg.norm(offset) == pytest.approx(0.05)


def test_camera_placement_rejects_bad_points():
    with pytest.raises(ValueError, match="'points' must have shape"):
        scene.camera_placement(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="got 0 points"):
        scene.camera_placement(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="1 are not finite"):
        scene.camera_placement(np.array([[0.0, 0, 0], [np.nan, 0, 0]]))
    with pytest.raises(ValueError, match="'margin'"):
        scene.camera_placement(np.zeros((2, 3)), margin=0)
    with pytest.raises(ValueError, match="'aspect' must be > 0, got 1.1, 0.02 and -1"):
        scene.camera_placement(np.zeros((2, 3)), aspect=-1)


def test_meshcat_html_opens_framed_on_the_clouds():
    g = torch.Generator().manual_seed(5)
    clouds = {"model": 0.05 * torch.randn(60, 3, generator=g) + torch.tensor([0.3, 0.0, 0.1]),
              "source": 0.04 * torch.randn(40, 3, generator=g), "empty": np.zeros((0, 3))}
    page = scene.meshcat_html(clouds)
    target, offset = scene.camera_placement(np.concatenate([np.asarray(c) for c in clouds.values()]))
    commands = _page_commands(page)
    props = [c for c in commands if c["type"] == "set_property"
             and c["path"] == "/Cameras/default/rotated/<object>" and c["property"] == "position"]
    assert len(props) == 1
    np.testing.assert_allclose(props[0]["value"], offset, atol=1e-6)
    _assert_drawing_moved_by(commands, -target)   # the orbit controls look at the world origin
    assert sorted(c["path"] for c in commands if c["type"] == "set_object") == [
        "/meshcat/empty", "/meshcat/model", "/meshcat/source"]
    _assert_plain_view(commands)
    assert _meshcat_children() == []


def _assert_drawing_moved_by(commands, shift):
    """``/meshcat`` (the clouds' parent) is translated by ``shift``; the camera node is not moved."""
    assert not [c for c in commands
                if c["type"] == "set_transform" and c["path"].startswith("/Cameras")]
    (move,) = [c for c in commands if c["type"] == "set_transform" and c["path"] == "/meshcat"]
    matrix = np.array(move["matrix"]).reshape(4, 4).T   # sent column-major
    np.testing.assert_allclose(matrix[:3, :3], np.eye(3))
    np.testing.assert_allclose(matrix[:3, 3], shift, atol=1e-6)


def _assert_plain_view(commands):
    """The page hides meshcat's grid and axes and paints its background white."""
    props = {(c["path"], c["property"]): c["value"]
             for c in commands if c["type"] == "set_property"}
    assert props[("/Grid", "visible")] is False and props[("/Axes", "visible")] is False
    assert props[("/Background", "top_color")] == [1, 1, 1]
    assert props[("/Background", "bottom_color")] == [1, 1, 1]


def test_meshcat_html_rejects_bad_clouds_before_starting_a_server():
    good = np.zeros((4, 3))
    with pytest.raises(ValueError, match="cloud 'bad' has points that are not finite"):
        scene.meshcat_html({"good": good, "bad": np.array([[0.0, np.inf, 0.0]])})
    with pytest.raises(ValueError, match=r"every cloud is empty \(\['a', 'b'\]\)"):
        scene.meshcat_html({"a": np.zeros((0, 3)), "b": torch.zeros(0, 3)})
    with pytest.raises(ValueError, match="a cloud that does not exist: 'sourse'"):
        scene.meshcat_html({"model": good, "source": good}, colors={"sourse": (0.0, 0.0, 1.0)})
    with pytest.raises(ValueError, match="colour of cloud 'source' must be 3 numbers in"):
        scene.meshcat_html({"model": good, "source": good}, colors={"source": (0.0, 0.0)})
    with pytest.raises(ValueError, match="colour of cloud 'source' must be 3 numbers in"):
        scene.meshcat_html({"model": good, "source": good}, colors={"source": (0, 0, 255)})
    assert _meshcat_children() == []


def test_meshcat_default_colours_skip_the_model_and_the_colours_given(monkeypatch):
    import meshcat.geometry as mg

    drawn, real = [], mg.PointCloud
    monkeypatch.setattr(mg, "PointCloud",
                        lambda **kw: drawn.append(kw["color"][:, 0]) or real(**kw))
    pts, blue = np.zeros((3, 3)), (0.15, 0.45, 0.85)
    scene.meshcat_html({"model": pts, "aligned": pts, "as_stored": pts}, colors={"as_stored": blue})
    np.testing.assert_allclose(drawn, [scene.MODEL_COLOR, scene.SOURCE_COLOR, blue], atol=1e-6)
    drawn.clear()  # the notebook 04 scene: its result cloud was green, not the red it promised
    scene.meshcat_html({"model": pts, "start": pts, "registered": pts}, colors={"start": blue})
    np.testing.assert_allclose(drawn, [scene.MODEL_COLOR, blue, scene.SOURCE_COLOR], atol=1e-6)
    drawn.clear()
    scene.meshcat_html({"a": pts, "b": pts, "c": pts}, colors={"a": scene.SOURCE_COLOR})
    np.testing.assert_allclose(drawn, [scene.SOURCE_COLOR, *scene.MESHCAT_PALETTE[1:3]], atol=1e-6)
    assert _meshcat_children() == []


def _quaternion_xyzw_to_matrix(q):
    """Rotation matrix of a unit quaternion given as three.js orders it, ``(x, y, z, w)``."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _trajectory_inputs(k=4):
    from minireg import lie

    g = torch.Generator().manual_seed(7)
    model = 0.04 * torch.randn(80, 3, generator=g, dtype=torch.float64)
    xi = torch.tensor([[0.06, -0.04, 0.05, 1.9, -1.1, 1.4]], dtype=torch.float64)  # 150 degrees
    poses = lie.se3_exp(torch.linspace(0, 1, k, dtype=torch.float64)[:, None] * xi)  # I ... H_0
    source = lie.transform_points(lie.se3_inverse(poses[-1]), model)
    return source, model, poses


def test_meshcat_trajectory_html_animates_the_source_along_the_poses():
    source, model, poses = _trajectory_inputs(k=4)
    page = scene.meshcat_trajectory_html(source, model, poses, seconds_per_pose=0.5, loop=False)
    commands = _page_commands(page)
    (anim,) = [c for c in commands if c["type"] == "set_animation"]
    assert anim["options"] == {"play": True, "repetitions": 1}
    (clip,) = anim["animations"]
    assert clip["path"] == "/meshcat/source" and clip["clip"]["fps"] == pytest.approx(2.0)
    tracks = {t["name"]: t["keys"] for t in clip["clip"]["tracks"]}
    assert sorted(tracks) == [".position", ".quaternion"]
    assert [k["time"] for k in tracks[".position"]] == [0, 1, 2, 3]   # frames, at 2 per second
    H = poses.numpy()
    np.testing.assert_allclose([k["value"] for k in tracks[".position"]], H[:, :3, 3], atol=1e-12)
    drawn = np.stack([_quaternion_xyzw_to_matrix(k["value"]) for k in tracks[".quaternion"]])
    np.testing.assert_allclose(drawn, H[:, :3, :3], atol=1e-9)
    (start,) = [c for c in commands if c["type"] == "set_transform" and c["path"] == "/meshcat/source"]
    np.testing.assert_allclose(np.array(start["matrix"]).reshape(4, 4).T, H[0], atol=1e-6)
    assert sorted(c["path"] for c in commands if c["type"] == "set_object") == [
        "/meshcat/model", "/meshcat/source"]
    moved = np.concatenate([source.numpy() @ h[:3, :3].T + h[:3, 3] for h in H])
    target, _ = scene.camera_placement(np.concatenate([model.numpy(), moved]))  # every pose in view
    _assert_drawing_moved_by(commands, -target)
    _assert_plain_view(commands)
    assert _meshcat_children() == []


def test_meshcat_trajectory_html_loops_holding_the_last_pose():
    source, model, poses = _trajectory_inputs(k=3)
    page = scene.meshcat_trajectory_html(source.float(), model.numpy(), poses.float())
    (anim,) = [c for c in _page_commands(page) if c["type"] == "set_animation"]
    assert anim["options"]["repetitions"] == float("inf")
    (clip,) = anim["animations"]
    keys = {t["name"]: t["keys"] for t in clip["clip"]["tracks"]}[".position"]
    assert len(keys) == 4 and keys[-1]["value"] == keys[-2]["value"]   # 3 poses + the hold
    assert _meshcat_children() == []


def test_meshcat_trajectory_html_rejects_bad_input_before_starting_a_server():
    source, model, poses = _trajectory_inputs(k=3)
    scaled = poses.clone()
    scaled[1, :3, :3] *= 2
    broken = poses.clone()
    broken[2, 0, 3] = float("nan")
    bad_source = source.clone()
    bad_source[5, 1] = float("inf")
    cases = [({"poses": poses[0]}, r"'poses' must have shape \(N, 4, 4\), got \(4, 4\)"),
             ({"poses": poses[:1]}, "'poses' must hold at least 2 poses to animate, got 1"),
             ({"poses": scaled}, "is not a rotation at flat batch index 1"),
             ({"poses": broken}, "'poses' has non-finite entries"),
             ({"source": torch.zeros(0, 3)}, "'source' is empty"),
             ({"source": bad_source}, "cloud 'source' has points that are not finite"),
             ({"model": model[:, :2]}, r"'model' must have shape \(N, 3\)"),
             ({"seconds_per_pose": 0.0}, "'seconds_per_pose' must be > 0, got 0.0"),
             ({"colors": {"target": (0, 0, 1)}}, "a cloud that does not exist: 'target'")]
    for change, message in cases:
        args = {"source": source, "model": model, "poses": poses, **change}
        with pytest.raises(ValueError, match=message):
            scene.meshcat_trajectory_html(**args)
    assert _meshcat_children() == []


def test_fill_fraction_measures_the_box_of_what_is_drawn(load_script):
    fill_fraction = load_script("scripts/screenshot_scenes.py").fill_fraction
    img = np.full((360, 800, 3), 255, dtype=np.uint8)                 # a white page
    assert fill_fraction(img) == (0.0, 0.0)
    img[90:270, 200:601] = (153, 153, 153)                             # a grey block
    img[100, 150] = (217, 51, 38)                                      # a red point to the left
    assert fill_fraction(img) == pytest.approx((451 / 800, 180 / 360))
    img[300, 300] = (250, 250, 250)                                    # within tol: background
    assert fill_fraction(img) == pytest.approx((451 / 800, 180 / 360))
    sky = np.linspace([135, 206, 250], [25, 25, 112], 360).astype(np.uint8)   # meshcat's sky
    grad = np.repeat(sky[:, None], 800, axis=1)
    grad[10:20, 0:40] = 0                                              # touching the left edge
    rgba = np.concatenate([grad, np.full((360, 800, 1), 255, np.uint8)], axis=-1)
    assert fill_fraction(rgba) == pytest.approx((40 / 800, 10 / 360))
    grad[180, :] = (136, 136, 136)                          # a horizon line across the page ...
    assert fill_fraction(grad)[0] == 0.05                   # ... is that row's background
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        fill_fraction(np.zeros((4, 4)))


def test_pose_cloud_limits_can_be_centred_on_a_pose(random_poses):
    from minireg import lie

    centre = lie.se3_exp(torch.tensor([[0.05, -0.02, 0.1, 0.3, 0.0, -0.4]]))[0]
    axes = viz.plot_pose_cloud(random_poses(), limits=(0.2, 0.05), centre=centre)
    rot, trans = viz.pose_coordinates(centre)
    for ax, middle, half in zip(axes, (rot[0], trans[0]), (0.2, 0.05)):
        lims = np.array([ax.get_xlim(), ax.get_ylim(), ax.get_zlim()])
        np.testing.assert_allclose(lims.mean(1), middle, atol=1e-6)
        np.testing.assert_allclose(lims[:, 1] - lims[:, 0], 2 * half, atol=1e-6)
    with pytest.raises(ValueError, match="'centre' places the fixed cubes of 'limits'"):
        viz.plot_pose_cloud(random_poses(), centre=centre)
    with pytest.raises(ValueError, match=r"'centre' must have shape \(4, 4\)"):
        viz.plot_pose_cloud(random_poses(), limits=(0.2, 0.05), centre=centre[None])
    plt.close("all")
