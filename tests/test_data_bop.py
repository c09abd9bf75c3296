"""BOP reader on a hand-written fixture in the exact shape of the BOP release (not our writer)."""

import json

import numpy as np
import pytest
from PIL import Image

from minireg.data import bop, bop_format

CUBE_PLY = """ply
format ascii 1.0
element vertex 8
property float x
property float y
property float z
property float nx
property float ny
property float nz
element face 12
property list uchar int vertex_indices
end_header
-50 -50 -50 0 0 -1
50 -50 -50 0 0 -1
50 50 -50 0 0 -1
-50 50 -50 0 0 -1
-50 -50 50 0 0 1
50 -50 50 0 0 1
50 50 50 0 0 1
-50 50 50 0 0 1
3 0 2 1
3 0 3 2
3 4 5 6
3 4 6 7
3 0 1 5
3 0 5 4
3 2 3 7
3 2 7 6
3 1 2 6
3 1 6 5
3 0 4 7
3 0 7 3
"""
R_ROW = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]  # 90 deg about z, row-major
K_ROW = [572.4114, 0.0, 325.2611, 0.0, 573.57043, 242.04899, 0.0, 0.0, 1.0]


def _dump(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


@pytest.fixture
def real_like(tmp_path):
    """``tmp/lm`` with models and ``tmp/lmo`` with one test image (two instances), BOP style."""
    lm, lmo = tmp_path / "lm", tmp_path / "lmo"
    (lm / "models").mkdir(parents=True)
    (lm / "models/obj_000005.ply").write_text(CUBE_PLY)
    _dump(lm / "models/models_info.json", {"5": {
        "diameter": 173.205, "min_x": -50.0, "min_y": -50.0, "min_z": -50.0, "size_x": 100.0,
        "size_y": 100.0, "size_z": 100.0, "symmetries_discrete": [[1, 0, 0, 0] * 4]}})
    _dump(lmo / "camera.json", {"cx": 325.2611, "cy": 242.04899, "depth_scale": 1.0,
                                "fx": 572.4114, "fy": 573.57043, "height": 480, "width": 640})
    _dump(lmo / "test_targets_bop19.json", [{"im_id": 3, "inst_count": 1, "obj_id": 5,
                                             "scene_id": 2}])
    sdir = lmo / "test/000002"
    _dump(sdir / "scene_gt.json", {"3": [
        {"cam_R_m2c": R_ROW, "cam_t_m2c": [10.0, -20.0, 800.0], "obj_id": 5},
        {"cam_R_m2c": [1, 0, 0, 0, 1, 0, 0, 0, 1], "cam_t_m2c": [0, 0, 900], "obj_id": 5}]})
    _dump(sdir / "scene_camera.json", {"3": {"cam_K": K_ROW, "depth_scale": 0.1,
                                             "cam_R_w2c": R_ROW, "cam_t_w2c": [0, 0, 0]}})
    _dump(sdir / "scene_gt_info.json", {"3": [
        {"bbox_obj": [1, 1, 4, 3], "bbox_visib": [1, 1, 4, 3], "px_count_all": 12,
         "px_count_valid": 12, "px_count_visib": 12, "visib_fract": 1.0},
        {"bbox_obj": [0, 0, 2, 2], "bbox_visib": [-1, -1, -1, -1], "px_count_all": 4,
         "px_count_valid": 4, "px_count_visib": 0, "visib_fract": 0.0}]})
    (sdir / "depth").mkdir()
    (sdir / "mask_visib").mkdir()
    depth = np.zeros((6, 8), np.uint16)
    depth[1:4, 1:5] = 7500  # 750 mm with depth_scale 0.1
    Image.fromarray(depth).save(sdir / "depth/000003.png")
    Image.fromarray((depth > 0).astype(np.uint8) * 255).save(sdir / "mask_visib/000003_000000.png")
    return tmp_path


def test_reads_release_layout(real_like):
    paths = bop.BopPaths.from_root(real_like / "lmo")
    assert paths.models_dir == (real_like / "lm/models").resolve()  # LM-O uses LM's models
    (real_like / "lm/train_pbr/000007").mkdir(parents=True)  # ... and LM's training images
    assert bop.list_scene_ids(paths, "train_pbr") == [7]
    assert paths.split_dir("test") == (real_like / "lmo/test").resolve()
    info = bop_format.read_models_info(paths.models_dir)[5]
    assert info.diameter == pytest.approx(0.173205) and info.symmetric
    assert info.extents == pytest.approx((0.1, 0.1, 0.1))
    mesh = bop_format.load_model_mesh(paths.model(5))
    assert mesh.extents == pytest.approx([100, 100, 100])  # file units: mm
    assert bop.read_targets(paths.root / "test_targets_bop19.json") == [bop.Target(2, 3, 5, 1)]
    assert bop.list_scene_ids(paths, "test") == [2]
    scene = bop.read_scene(paths, "test", 2)
    g0, g1 = scene.gt[3]
    assert (g0.obj_id, g0.inst_id, g0.visib_fract, g1.inst_id) == (5, 0, 1.0, 1)
    np.testing.assert_allclose(g0.cam_T_m2c[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(g0.cam_T_m2c[:3, 3], [0.01, -0.02, 0.8])  # metres
    K, depth_scale = scene.cameras[3]
    np.testing.assert_allclose(K.reshape(-1), K_ROW)
    assert depth_scale == 0.1
    depth = bop_format.read_depth_mm(paths.depth("test", 2, 3), depth_scale)
    assert depth.shape == (6, 8) and depth.max() == pytest.approx(750.0)
    assert bop_format.read_mask(paths.mask("test", 2, 3, 0)).sum() == 12
    assert bop_format.read_camera_json(paths.root)["K"][1, 1] == pytest.approx(573.57043)


def test_pose_round_trip():
    T = bop_format.pose_from_bop(R_ROW, [10.0, -20.0, 800.0])
    back = bop_format.pose_to_bop(T)
    np.testing.assert_allclose(back["cam_R_m2c"], R_ROW)
    np.testing.assert_allclose(back["cam_t_m2c"], [10.0, -20.0, 800.0])


def test_missing_scene_gt_names_the_file(real_like):
    target = real_like / "lmo/test/000002/scene_gt.json"
    target.unlink()
    paths = bop.BopPaths.from_root(real_like / "lmo")
    with pytest.raises(bop_format.BopMissingFile, match="000002/scene_gt.json"):
        bop.read_scene(paths, "test", 2)


@pytest.mark.parametrize("name", ["scene_gt.json", "scene_camera.json", "scene_gt_info.json"])
def test_corrupt_json_names_the_file(real_like, name):
    target = real_like / "lmo/test/000002" / name
    target.write_text(target.read_text()[:-7])
    with pytest.raises(bop_format.BopFormatError, match=name):
        bop.read_scene(bop.BopPaths.from_root(real_like / "lmo"), "test", 2)


def test_malformed_entries_name_the_file(real_like):
    sdir = real_like / "lmo/test/000002"
    gt = json.loads((sdir / "scene_gt.json").read_text())
    gt["3"][1]["cam_R_m2c"] = [1, 0, 0]
    _dump(sdir / "scene_gt.json", gt)
    with pytest.raises(bop_format.BopFormatError, match=r"scene_gt.json \(image 3, instance 1\)"):
        bop.read_scene(bop.BopPaths.from_root(real_like / "lmo"), "test", 2)
    _dump(sdir / "scene_gt.json", {"three": []})
    with pytest.raises(bop_format.BopFormatError, match="image ids"):
        bop.read_scene(bop.BopPaths.from_root(real_like / "lmo"), "test", 2)


def test_nan_intrinsics_are_reported_per_image(real_like):
    sdir = real_like / "lmo/test/000002"
    (sdir / "scene_camera.json").write_text(
        (sdir / "scene_camera.json").read_text().replace("572.4114", "NaN"))
    scene = bop.read_scene(bop.BopPaths.from_root(real_like / "lmo"), "test", 2)
    assert 3 not in scene.cameras and "scene_camera.json" in scene.camera_errors[3]
    assert len(scene.gt[3]) == 2  # the annotations themselves are kept
    cam = real_like / "lmo/camera.json"
    cam.write_text(cam.read_text().replace("572.4114", "NaN"))
    with pytest.raises(bop_format.BopFormatError, match="camera.json"):
        bop_format.read_camera_json(real_like / "lmo")


def test_truncated_png_and_missing_files(real_like):
    png = real_like / "lmo/test/000002/depth/000003.png"
    png.write_bytes(png.read_bytes()[:40])
    with pytest.raises(bop_format.BopFormatError, match="000003.png"):
        bop_format.read_depth_mm(png, 0.1)
    with pytest.raises(bop_format.BopMissingFile, match="000003_000001.png"):
        bop_format.read_mask(png.parent.parent / "mask_visib/000003_000001.png")
    with pytest.raises(bop_format.BopMissingFile, match="obj_000007.ply"):
        bop_format.load_model_mesh(real_like / "lm/models/obj_000007.ply")
    (real_like / "lm/models/models_info.json").unlink()
    with pytest.raises(bop_format.BopMissingFile, match="models_info.json"):
        bop_format.read_models_info(real_like / "lm/models")


def test_broken_model_file(real_like):
    ply = real_like / "lm/models/obj_000005.ply"
    ply.write_text(CUBE_PLY[:200])
    with pytest.raises(bop_format.BopFormatError, match="obj_000005.ply"):
        bop_format.load_model_mesh(ply)


def test_pairs_from_release_layout(real_like):
    """build_pairs on the LM-O-like fixture: depth_scale 0.1, per-image K, LM's models."""
    from minireg.data.pairs import build_pairs

    pairs = build_pairs(real_like / "lmo", n_source=16, n_model=64, min_points=4, cache=False)
    assert len(pairs) == 1 and pairs.report.n_resampled == 1
    s = pairs[0]
    assert (s["scene_id"], s["im_id"], s["obj_id"], s["inst_id"]) == (2, 3, 5, 0)
    v, u = np.mgrid[1:4, 1:5]
    K = np.array(K_ROW).reshape(3, 3)
    pts = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) * 0.75
    np.testing.assert_allclose(s["source_centroid"], pts.reshape(-1, 3).mean(0), atol=1e-6)
    assert s["model_diameter"] == pytest.approx(0.173205) and s["symmetric"]
    assert s["model"].abs().max() <= 0.0501  # metres


# ---- issue 11: rotations, intrinsics, malformed entries, targets -----------------------------

def _edit_gt(root, fn, name="scene_gt.json"):
    """Apply ``fn`` to the parsed ``test/000002/{name}`` of the fixture and write it back."""
    path = root / "lmo/test/000002" / name
    data = json.loads(path.read_text())
    fn(data)
    _dump(path, data)


def _read(root):
    return bop.read_scene(bop.BopPaths.from_root(root / "lmo"), "test", 2)


REFLECTION = [1, 0, 0, 0, 1, 0, 0, 0, -1]
NOT_ROTATIONS = {"zeros": [0] * 9, "reflection": REFLECTION, "2I": [2, 0, 0, 0, 2, 0, 0, 0, 2],
                 "1.1R": [1.1 * r for r in R_ROW], "nan": [float("nan")] + R_ROW[1:]}


@pytest.mark.parametrize("name", NOT_ROTATIONS)
def test_no_rotation_is_rejected_naming_the_instance(real_like, name):
    def bad(gt):
        gt["3"][1]["cam_R_m2c"] = NOT_ROTATIONS[name]

    _edit_gt(real_like, bad)
    with pytest.raises(bop_format.BopFormatError,
                       match=r"scene_gt.json \(image 3, instance 1\): cam_R_m2c (is no rotation|has "
                             r"non-finite)"):
        _read(real_like)
    with pytest.raises(bop_format.BopFormatError, match="is no rotation|non-finite"):
        bop_format.pose_from_bop(NOT_ROTATIONS[name], [0, 0, 500])


def test_near_rotation_is_projected_onto_SO3(real_like):
    """TUD-L-like: det(R) = 1.0115 (a scaled rotation) and a small non-orthogonal perturbation."""
    R = np.array(R_ROW).reshape(3, 3)
    scaled = (R * 1.0115 ** (1 / 3)).reshape(-1).tolist()
    skew = (R + np.array([[0, 0.01, 0], [0, 0, 0], [0, 0, 0]])).reshape(-1).tolist()

    def near(gt):
        gt["3"][0]["cam_R_m2c"], gt["3"][1]["cam_R_m2c"] = scaled, skew

    _edit_gt(real_like, near)
    g0, g1 = _read(real_like).gt[3]
    for g in (g0, g1):
        Rp = g.cam_T_m2c[:3, :3]
        np.testing.assert_allclose(Rp.T @ Rp, np.eye(3), atol=1e-12)
        assert np.linalg.det(Rp) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(g0.cam_T_m2c[:3, :3], R, atol=1e-12)  # the nearest rotation
    s2 = 1.0115 ** (2 / 3)
    assert g0.rot_deviation == pytest.approx(np.sqrt(3) * (s2 - 1))  # ||(s^2 - 1) I||_F, ~0.0133
    assert 0.005 < g1.rot_deviation < bop_format.ROT_TOL
    np.testing.assert_allclose(g0.cam_T_m2c[:3, 3], [0.01, -0.02, 0.8])  # translation untouched
    # an exact rotation is used as stored, bit for bit
    assert np.array_equal(bop_format.pose_from_bop(R_ROW, [0, 0, 1])[:3, :3], R)
    assert bop_format.rotation_from_bop(R_ROW)[1] == 0.0


BAD_CAMERAS = {
    "singular_K": ({"cam_K": K_ROW[:6] + [0.0, 0.0, 0.0]}, "singular"),
    "depth_scale_null": ({"cam_K": K_ROW, "depth_scale": None}, "depth_scale .*None"),
    "depth_scale_zero": ({"cam_K": K_ROW, "depth_scale": 0}, "depth_scale .*0"),
    "depth_scale_negative": ({"cam_K": K_ROW, "depth_scale": -0.1}, "depth_scale .*-0.1"),
    "depth_scale_inf": ({"cam_K": K_ROW, "depth_scale": float("inf")}, "depth_scale .*inf"),
    "depth_scale_text": ({"cam_K": K_ROW, "depth_scale": "x"}, "depth_scale .*'x'"),
    "not_an_object": ([1, 2], "expected an object"),
}


@pytest.mark.parametrize("name", BAD_CAMERAS)
def test_bad_scene_camera_names_file_and_image(real_like, name):
    entry, msg = BAD_CAMERAS[name]
    path = real_like / "lmo/test/000002/scene_camera.json"
    with pytest.raises(bop_format.BopFormatError, match=rf"scene_camera.json: image 3.*{msg}"):
        bop_format.camera_from_bop(entry, path, 3)
    _dump(path, {"3": entry})
    scene = _read(real_like)
    assert 3 not in scene.cameras and "scene_camera.json: image 3" in scene.camera_errors[3]
    from minireg.data.pairs import build_pairs  # the builder skips the image, naming it

    pairs = build_pairs(real_like / "lmo", n_source=16, n_model=64, min_points=4, cache=False)
    assert len(pairs) == 0 and pairs.report.skipped == {"bad_intrinsics": 1}
    assert "scene_camera.json: image 3" in pairs.report.examples["bad_intrinsics"][0]


@pytest.mark.parametrize("value", [None, 0, -1.0, "x"])
def test_bad_camera_json_depth_scale(real_like, value):
    cam = json.loads((real_like / "lmo/camera.json").read_text())
    _dump(real_like / "lmo/camera.json", {**cam, "depth_scale": value})
    with pytest.raises(bop_format.BopFormatError, match=r"camera.json: depth_scale must be"):
        bop_format.read_camera_json(real_like / "lmo")


def _drop_t(gt):
    del gt["3"][1]["cam_t_m2c"]


def _short_R(gt):
    gt["3"][1]["cam_R_m2c"] = R_ROW[:8]


def _bad_obj(gt):
    gt["3"][1]["obj_id"] = "five"


def _unwrapped(gt):  # one entry where the list of entries belongs (its 3 keys vs 2 infos)
    gt["3"] = gt["3"][0]


@pytest.mark.parametrize("edit, msg", [
    (_drop_t, r"\(image 3, instance 1\): malformed entry \(no cam_t_m2c\)"),
    (_short_R, r"\(image 3, instance 1\): cam_R_m2c must have 9 numbers, got 8"),
    (_bad_obj, r"\(image 3, instance 1\): malformed entry \(obj_id 'five'\)"),
    (_unwrapped, r": image 3 is no list of instances")])
def test_malformed_gt_entry_is_blamed_not_the_info_count(real_like, edit, msg):
    _edit_gt(real_like, edit)
    if edit is not _unwrapped:  # (it has 3 keys against 2 infos already)
        _edit_gt(real_like, lambda info: info["3"].append(info["3"][0]), "scene_gt_info.json")
    # the counts differ, but the malformed entry itself is named
    with pytest.raises(bop_format.BopFormatError, match=r"scene_gt.json ?" + msg):
        _read(real_like)


def test_info_problems_name_scene_gt_info(real_like):
    _edit_gt(real_like, lambda info: info["3"][1].pop("visib_fract"), "scene_gt_info.json")
    with pytest.raises(bop_format.BopFormatError,
                       match=r"scene_gt_info.json \(image 3, instance 1\): malformed entry"):
        _read(real_like)
    _edit_gt(real_like, lambda info: info["3"].pop(), "scene_gt_info.json")
    with pytest.raises(bop_format.BopFormatError,
                       match="scene_gt_info.json: image 3 has 1 entries"):
        _read(real_like)


def test_targets_with_bad_inst_count_are_kept_with_their_problem(real_like):
    path = real_like / "lmo/test_targets_bop19.json"
    good = {"im_id": 3, "obj_id": 5, "scene_id": 2}
    _dump(path, [{**good, "inst_count": n} for n in (-1, 0, 1.5, True, "2", 2.0, 1)])
    tgs = bop.read_targets(path)
    assert [t.inst_count for t in tgs] == [0, 0, 0, 0, 0, 2, 1]
    assert [t.problem is None for t in tgs] == [False] * 5 + [True] * 2
    assert tgs[0].problem == "inst_count -1 is not a positive integer"
    _dump(path, [good])
    with pytest.raises(bop_format.BopFormatError,
                       match=r"test_targets_bop19.json target 0: malformed"):
        bop.read_targets(path)
