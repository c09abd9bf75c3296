"""Renders of the real BOP models: models folder lookup, loading, ids and files kept, pose
distribution, occluders, independent splits, pairs. Needs the BOP models (the ``bop_models``
fixture of ``conftest.py``: given by ``MINIREG_BOP_MODELS`` or fetched); the lookup, fetch and
error tests run without them."""

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from minireg.data import bop, bop_format, render
from minireg.data import bop_synth as bs
from minireg.data import synthetic as synth
from minireg.data.models import ENV_VAR, bop_models_dir, load_bop_objects
from minireg.lie import transform_points

pytestmark = pytest.mark.filterwarnings("ignore:.*fewer than .* targets")  # tiny renders
QUIET = render.DepthNoise(sigma_at_half_m=0.0)  # noise-free depth for geometric checks


@pytest.fixture(scope="module")
def tudl_models(bop_models):
    return bop_models["tudl"]


@pytest.fixture(scope="module")
def lm_models(bop_models):
    return bop_models["lm"]


def _tiny_tudl(**layout_changes):
    spec = bs.tiny_spec("tudl", n_images=3, camera_scale=0.5)
    layout = replace(spec.config.layout, occluders=render.Occluders(probability=0.6),
                     **layout_changes)
    return replace(spec, config=replace(spec.config, noise=QUIET, layout=layout))


@pytest.fixture(scope="module")
def tudl_render(tmp_path_factory, tudl_models):
    root = tmp_path_factory.mktemp("bop_synth") / "tudl"
    spec = _tiny_tudl()
    for split in ("test", "val", "train"):
        bs.ensure_bop_synth(spec, split, progress=False, root=root)
    return spec, root


# ---- models folder lookup (no models needed) -------------------------------------------------

def _fake_models(folder):
    folder.mkdir(parents=True)
    (folder / "models_info.json").write_text('{"1": {"diameter": 100.0}}')
    return folder


@pytest.mark.parametrize("layout", ["parent", "dataset_root", "models"])
def test_models_dir_accepts_three_layouts(tmp_path, monkeypatch, layout):
    models = _fake_models(tmp_path / "bop" / "lm" / "models")
    given = {"parent": tmp_path / "bop", "dataset_root": models.parent, "models": models}[layout]
    assert bop_models_dir("lmo", given) == models  # LM-O uses LM's models
    monkeypatch.setenv(ENV_VAR, str(given))
    assert bop_models_dir("lm") == models


def test_models_dir_defaults_to_data_dir(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setenv("MINIREG_DATA_DIR", str(tmp_path))
    models = _fake_models(tmp_path / "tudl" / "models")
    assert bop_models_dir("tudl") == models


def test_missing_models_folder_names_dataset_paths_and_command(tmp_path, monkeypatch):
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "nowhere"))
    with pytest.raises(FileNotFoundError, match=r"'lmo'.*nowhere/lm/models.*download_bop.py "
                                                r"--dataset lm --models-only"):
        bop_models_dir("lmo")
    (tmp_path / "empty" / "models").mkdir(parents=True)  # a folder without models_info.json
    with pytest.raises(FileNotFoundError, match="empty/models"):
        bop_models_dir("tudl", tmp_path / "empty")
    monkeypatch.delenv(ENV_VAR)
    monkeypatch.setenv("MINIREG_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("MINIREG_BOP_URL", "http://127.0.0.1:9")  # offline: nothing listens there
    with pytest.raises(FileNotFoundError, match=r"data/tudl/models.*data/bop/tudl/models.*"
                                                r"fetching them failed: could not reach"):
        bop_models_dir("tudl")
    with pytest.raises(ValueError, match="'ycbv'"):
        bop_models_dir("ycbv")


# ---- loading ---------------------------------------------------------------------------------

def test_load_bop_objects_keeps_bop_frame_ids_and_symmetries(tudl_models, lm_models):
    objs = load_bop_objects(tudl_models)
    info = json.loads((tudl_models / "models_info.json").read_text())
    assert [o.obj_id for o in objs] == [1, 2, 3] and objs[0].name == "obj_000001"
    for o in objs:
        row = info[str(o.obj_id)]
        np.testing.assert_allclose(o.mesh.bounds[0], [row[f"min_{a}"] * 1e-3 for a in "xyz"],
                                   atol=1e-6)  # metres, not re-centred
        assert o.source == tudl_models / f"obj_{o.obj_id:06d}.ply"
    glue, ape = load_bop_objects(lm_models, [11, 1])
    assert len(glue.symmetries_discrete) >= 1 and len(glue.symmetries_discrete[0]) == 16
    assert ape.symmetries_discrete == () and ape.obj_id == 1


def test_load_bop_objects_bad_inputs_name_the_file(tudl_models, lm_models, tmp_path):
    with pytest.raises(bop_format.BopMissingFile, match="obj_000003.ply"):
        load_bop_objects(lm_models, [3])  # in models_info.json, no PLY (the bowl)
    with pytest.raises(bop_format.BopFormatError, match="no entry for object 99"):
        load_bop_objects(tudl_models, [99])
    bad = tmp_path / "models"
    shutil.copytree(tudl_models, bad)
    ply = bad / "obj_000003.ply"
    ply.write_bytes(ply.read_bytes()[:2000])  # header and a few vertices: truncated
    with pytest.raises(bop_format.BopFormatError, match="obj_000003.ply"):
        load_bop_objects(bad, [3])
    (bad / "models_info.json").write_text("{not json")
    with pytest.raises(bop_format.BopFormatError, match="models_info.json"):
        load_bop_objects(bad)


# ---- poses -------------------------------------------------------------------------------------

def _elevation_deg(T):
    cam_in_model = -T[:3, :3].T @ T[:3, 3]
    return np.rad2deg(np.arcsin(cam_in_model[2] / np.linalg.norm(cam_in_model)))


@pytest.mark.parametrize("name", ["tudl", "lm", "lmo"])
def test_poses_follow_the_view_sphere(name):
    spec = bs.BOP_SYNTH[name]
    cam, layout = spec.config.camera, spec.config.layout
    view = layout.view
    rng = np.random.default_rng(0)
    radii = [0.1] * len(spec.obj_ids)
    poses = [T for _ in range(50 if name == "lmo" else 200)
             for _, T in render.sample_poses(rng, radii, cam, layout)]
    assert len(poses) >= 200
    elev = np.array([_elevation_deg(T) for T in poses])
    dist = np.array([np.linalg.norm(T[:3, 3]) for T in poses])
    assert view.elevation_deg[0] - 1e-6 <= elev.min() and elev.max() <= view.elevation_deg[1] + 1e-6
    assert view.distance_m[0] <= dist.min() and dist.max() <= view.distance_m[1]
    sin_band = np.sin(np.deg2rad(view.elevation_deg))
    assert np.mean(np.sin(np.deg2rad(elev))) == pytest.approx(sin_band.mean(), abs=0.1)  # area
    uv = np.array([cam.K() @ T[:3, 3] / T[2, 3] for T in poses])[:, :2]
    assert np.all((uv >= 0) & (uv <= [cam.width, cam.height]))
    azimuth = np.array([np.arctan2(*(-T[:3, :3].T @ T[:3, 3])[1::-1]) for T in poses])
    assert np.histogram(azimuth, bins=4, range=(-np.pi, np.pi))[0].min() >= 0.15 * len(poses)
    for T in poses:
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_view_rotation_without_roll_keeps_model_up_in_the_image():
    view = render.ViewSphere(elevation_deg=(0.0, 60.0), roll=False)
    rng = np.random.default_rng(1)
    for _ in range(20):
        ray = np.array([0.1, -0.05, 1.0]) / np.linalg.norm([0.1, -0.05, 1.0])
        R = render.view_rotation(rng, view, ray)
        assert (R @ [0, 0, 1.0])[1] < 0  # model z -> image up (camera -y)
        d = -R.T @ ray  # camera direction in the model frame
        assert 0.0 <= np.rad2deg(np.arcsin(d[2])) <= 60.0


# ---- renders -------------------------------------------------------------------------------------

def test_render_keeps_bop_ids_and_files_byte_identical(tudl_render, tudl_models):
    spec, root = tudl_render
    for name in ["models_info.json"] + [f"obj_{i:06d}.ply" for i in spec.obj_ids]:
        assert (root / "models" / name).read_bytes() == (tudl_models / name).read_bytes()
    paths = bop.BopPaths.from_root(root)
    for scene_id, obj_id in zip((1, 2, 3), spec.obj_ids):  # one object per scene, as TUD-L
        scene = bop.read_scene(paths, "test", scene_id)
        assert {g.obj_id for insts in scene.gt.values() for g in insts} == {obj_id}
    for split, targets in (("test", "test_targets_bop19.json"), ("val", "val_targets_bop19.json")):
        assert (root / split).is_dir()
        for t in bop.read_targets(root / targets):
            info = json.loads((paths.scene_dir(split, t.scene_id) / "scene_gt_info.json")
                              .read_text())[str(t.im_id)][0]
            assert info["visib_fract"] >= 0.7 and t.obj_id in spec.target_obj_ids
    cam = bop_format.read_camera_json(root)
    assert (cam["width"], cam["height"]) == (320, 240) and cam["K"][0, 0] == pytest.approx(257.5)


def test_lmo_render_keeps_lm_ids_and_targets_only_lmo_objects(tmp_path, lm_models):
    spec = replace(bs.tiny_spec("lmo", n_images=3, camera_scale=0.5), obj_ids=(1, 2, 4, 5, 10),
                   target_obj_ids=(1, 5, 10))
    with pytest.warns(UserWarning, match=r"minireg-lmo-synth-tiny test: objects \{1: \d+"):
        root = bs.ensure_bop_synth(spec, "test", progress=False, root=tmp_path)
    names = sorted(p.name for p in (root / "models").iterdir())
    assert names == ["models_info.json"] + [f"obj_{i:06d}.ply" for i in (1, 2, 4, 5, 10)]
    for name in names:
        assert (root / "models" / name).read_bytes() == (lm_models / name).read_bytes()
    scene = bop.read_scene(bop.BopPaths.from_root(root), "test", 1)
    assert {g.obj_id for insts in scene.gt.values() for g in insts} <= {1, 2, 4, 5, 10}
    assert all(3 <= len(insts) <= 5 for insts in scene.gt.values())
    assert {t.obj_id for t in bop.read_targets(root / "test_targets_bop19.json")} <= {1, 5, 10}


def test_lm_render_shows_one_lm_object_per_scene_with_lm_targets(tmp_path, lm_models):
    """The LINEMOD block's render: scene k shows LM object k of LM_IDS alone, LM's camera."""
    spec = replace(bs.tiny_spec("lm", n_images=2, camera_scale=0.5), obj_ids=(1, 5, 9),
                   target_obj_ids=(1, 5, 9), targets_per_obj=1, val_size=(3, 2),
                   test_size=(3, 2), train_size=(3, 2))
    root = bs.ensure_bop_synth(spec, "test", progress=False, root=tmp_path)
    paths = bop.BopPaths.from_root(root)
    for scene_id, obj_id in zip((1, 2, 3), (1, 5, 9), strict=True):
        scene = bop.read_scene(paths, "test", scene_id)
        assert {g.obj_id for insts in scene.gt.values() for g in insts} == {obj_id}
    assert {t.obj_id for t in bop.read_targets(root / "test_targets_bop19.json")} <= {1, 5, 9}
    assert bop_format.read_camera_json(root)["K"][0, 0] == pytest.approx(572.4114 / 2)


def test_occluders_appear_in_depth_without_gt_or_mask(tudl_render):
    _, root = tudl_render
    paths = bop.BopPaths.from_root(root)
    n_occluded = n_hidden = 0
    for split in ("test", "val", synth.TRAIN_SPLIT):
        for scene_id in bop.list_scene_ids(paths, split):
            scene = bop.read_scene(paths, split, scene_id, need_info=True)
            info = json.loads((paths.scene_dir(split, scene_id) / "scene_gt_info.json").read_text())
            for im_id, insts in scene.gt.items():
                assert len(insts) == 1 and len(info[str(im_id)]) == 1  # the target only
                depth = bop_format.read_depth_mm(paths.depth(split, scene_id, im_id), 1.0)
                m = bop_format.read_mask(paths.mask(split, scene_id, im_id, 0, visib=False))
                mv = bop_format.read_mask(paths.mask(split, scene_id, im_id, 0))
                assert not (paths.mask(split, scene_id, im_id, 1)).exists()
                n_occluded += bool(((depth > 0) & ~m).any())  # only an occluder is there
                row = info[str(im_id)][0]
                assert not (mv & ~m).any() and row["px_count_visib"] == mv.sum()
                assert row["visib_fract"] == pytest.approx(mv.sum() / row["px_count_all"])
                n_hidden += bool((m & ~mv).any())  # the target is one object: only occluders
    assert n_occluded >= 3 and n_hidden >= 1  # probability 0.6 in this render


def test_splits_are_independent_draws(tudl_render):
    _, root = tudl_render
    paths = bop.BopPaths.from_root(root)
    poses = {}
    for split in ("test", "val", synth.TRAIN_SPLIT):
        poses[split] = [g.cam_T_m2c for s in bop.list_scene_ids(paths, split)
                        for insts in bop.read_scene(paths, split, s).gt.values() for g in insts]
    for a, b in (("test", "val"), ("test", synth.TRAIN_SPLIT), ("val", synth.TRAIN_SPLIT)):
        assert not any(np.allclose(p, q, atol=1e-6) for p in poses[a] for q in poses[b]), (a, b)


def test_pairs_on_the_render_map_source_onto_model(tudl_render):
    spec, root = tudl_render
    pairs = bs.load_bop_synth(spec, "test", root=root, progress=False, n_source=64, n_model=128,
                              cache=False)
    assert len(pairs) == len(bop.read_targets(root / "test_targets_bop19.json")) >= 3
    for s in pairs:
        mesh = bop_format.load_model_mesh(root / "models" / f"obj_{s['obj_id']:06d}.ply")
        dense = cKDTree(trimesh.sample.sample_surface(mesh, 50_000, seed=1)[0] * 1e-3)
        dist, _ = dense.query(transform_points(s["H0"], s["source"]).numpy())
        assert dist.mean() < 3e-3, f"scene {s['scene_id']} image {s['im_id']}"
    train = bs.load_bop_synth(spec, "train", root=root, progress=False, n_source=64, n_model=128,
                              cache=False)
    assert len(train) >= 1 and all(s["visib_fract"] >= 0.5 for s in train)


def test_ensure_is_stamped_and_rerenders_on_change(tudl_render, tmp_path):
    spec, root = tudl_render
    stamp = root / "test.minireg.json"
    mtime = stamp.stat().st_mtime_ns
    assert bs.ensure_bop_synth(spec, "test", progress=False, root=root) == root
    assert stamp.stat().st_mtime_ns == mtime, "second call must not render again"
    meta = json.loads(stamp.read_text())
    assert meta["split"] == "test" and set(meta["models"]) >= {"models_info.json",
                                                               "obj_000001.ply"}
    with pytest.raises(ValueError, match="'train_real'"):
        bs.ensure_bop_synth(spec, "train_real", root=root)
    with pytest.raises(ValueError, match="'ycbv'"):
        bs.ensure_bop_synth("ycbv", "test", root=root)
    with pytest.raises(FileNotFoundError, match="tudl"):
        bs.ensure_bop_synth(spec, "test", models_dir=tmp_path / "none", root=root)


def test_the_widened_copy_is_drawn_once_beside_the_render_and_stamped(tudl_render):
    spec, root = tudl_render
    wide = bs.ensure_wide(spec, "train", progress=False, root=root)
    assert wide == root.with_name(root.name + "-wide")
    stamp = json.loads((wide / "train_synt.minireg.json").read_text())
    assert stamp["render"] == json.loads((root / "train_synt.minireg.json").read_text())
    assert stamp["wide_version"] == bs.WIDE_VERSION and stamp["seed"] == 0
    assert stamp["report"]["images"] == 3 * 3  # tiny: 3 scenes of 3 images
    mtime = (wide / "train_synt.minireg.json").stat().st_mtime_ns
    assert bs.ensure_wide(spec, "train", progress=False, root=root) == wide
    assert (wide / "train_synt.minireg.json").stat().st_mtime_ns == mtime, "drawn again"
    clean, widened = (bs.load_bop_synth(spec, "train", root=root, progress=False, n_source=64,
                                        n_model=128, cache=False, wide=w) for w in (False, True))

    def accounted(pairs):  # every instance is kept, skipped or filtered, never dropped
        r = pairs.report
        return r.n_kept + sum(r.skipped.values()) + sum(r.filtered.values())

    assert len(widened) >= 1 and accounted(widened) == accounted(clean)
    per_image = json.loads((wide / "train_synt_widened.json").read_text())["per_image"]
    touched = {k for k, labels in per_image.items() if labels}
    assert touched, "no image of the tiny split was perturbed"


def test_minireg_synth_stamps_ignore_the_new_layout_fields():
    meta = synth.config_meta(synth.MINIREG_SYNTH)
    assert "view" not in meta["config"]["layout"] and "occluders" not in meta["config"]["layout"]
    tudl = synth.config_meta(bs.TUDL_SYNTH)["config"]["layout"]
    assert tudl["view"]["elevation_deg"] == [-25.0, 90.0]
    assert tudl["occluders"]["probability"] == 0.3
