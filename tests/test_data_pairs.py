"""Pairs from a tiny synthetic BOP dataset: H0 correctness, skips, cache, dataset augmentation."""

import json
import os
import shutil
import time

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image
from scipy.spatial import cKDTree
from torch.utils.data import DataLoader

from minireg.data import bop, bop_format
from minireg.data.dataset import Augment, PairDataset
from minireg.data.pairs import build_pairs
from minireg.frames import H0_to_cam_T_m2c
from minireg.lie import transform_points

SMALL = {"n_source": 128, "n_model": 256, "cache": False}


@pytest.fixture(scope="module")
def test_pairs(tiny_bop_seed11):
    return build_pairs(tiny_bop_seed11, "test", cache=False)


@pytest.fixture
def copy(tiny_bop_seed11, tmp_path):
    dst = tmp_path / "ds"
    shutil.copytree(tiny_bop_seed11, dst)
    return dst


def _n_targets(root):
    return len(bop.read_targets(root / "test_targets_bop19.json"))


def test_H0_maps_source_onto_model_surface(tiny_bop_seed11, test_pairs):
    assert len(test_pairs) == _n_targets(tiny_bop_seed11) >= 10
    dense = {}
    for s in test_pairs:
        if s["obj_id"] not in dense:
            path = bop.BopPaths.from_root(tiny_bop_seed11).model(s["obj_id"])
            mesh = bop_format.load_model_mesh(path)
            dense[s["obj_id"]] = cKDTree(trimesh.sample.sample_surface(mesh, 100_000, seed=1)[0]
                                         * 1e-3)
        dist, _ = dense[s["obj_id"]].query(transform_points(s["H0"], s["source"]).numpy())
        assert dist.mean() < 3e-3, f"instance {s['scene_id']}/{s['im_id']}/{s['inst_id']}"


def test_bop_pose_round_trips(tiny_bop_seed11, test_pairs):
    scene = bop.read_scene(bop.BopPaths.from_root(tiny_bop_seed11), "test", 1)
    for s in test_pairs:
        back = H0_to_cam_T_m2c(s["H0"].double(), s["source_centroid"].double())
        torch.testing.assert_close(back.float(), s["cam_T_m2c"], atol=1e-5, rtol=0)
        gt = scene.gt[s["im_id"]][s["inst_id"]].cam_T_m2c
        np.testing.assert_allclose(s["cam_T_m2c"].numpy(), gt, atol=1e-6)


def test_sample_contract(test_pairs):
    s = test_pairs[0]
    assert s["source"].shape == (512, 3) and s["model"].shape == (1024, 3)
    assert all(s[k].dtype == torch.float32 for k in ("source", "model", "H0", "cam_T_m2c"))
    assert s["source_centroid"].shape == (3,) and isinstance(s["symmetric"], bool)
    assert 0.05 < s["model_diameter"] < 0.3 and 0 < s["visib_fract"] <= 1
    assert s["source"].mean(0).norm() < 0.01  # centred on the mean of the cleaned cloud
    assert s["model"].abs().max() < 0.15  # model frame, metres
    assert list(test_pairs) == test_pairs.samples and len(test_pairs) == len(test_pairs.samples)


def test_seeded_and_deterministic(tiny_bop_seed11):
    a, b, c = (build_pairs(tiny_bop_seed11, seed=seed, **SMALL) for seed in (5, 5, 6))
    assert torch.equal(a[3]["source"], b[3]["source"]) and torch.equal(a[3]["model"], b[3]["model"])
    assert not torch.equal(a[3]["source"], c[3]["source"])


def test_resampling_with_replacement_is_counted(tiny_bop_seed11):
    pairs = build_pairs(tiny_bop_seed11, n_source=50_000, n_model=64, cache=False)
    assert pairs.report.n_resampled == len(pairs) > 0
    assert "with replacement" in str(pairs.report)


def test_training_split_filters(tiny_bop_seed11):
    pairs = build_pairs(tiny_bop_seed11, "train_synt", targets=None, **SMALL)
    paths = bop.BopPaths.from_root(tiny_bop_seed11)
    scene = bop.read_scene(paths, "train_synt", 1, need_info=True)
    n_all = sum(len(v) for v in scene.gt.values())
    rep = pairs.report
    assert len(pairs) + sum(rep.skipped.values()) + sum(rep.filtered.values()) == n_all
    assert all(s["visib_fract"] >= 0.5 for s in pairs)
    strict = build_pairs(tiny_bop_seed11, "train_synt", targets=None, min_valid_px=10**9, **SMALL)
    assert len(strict) == 0 and strict.report.filtered["few_valid_pixels"] > 0
    only = build_pairs(tiny_bop_seed11, "train_synt", targets=None, obj_ids=[2], **SMALL)
    assert {s["obj_id"] for s in only} == {2} and only.report.filtered["obj_id_not_selected"] > 0


def test_cache_hit_on_second_call(tiny_bop_seed11, tmp_path):
    t0 = time.perf_counter()
    first = build_pairs(tiny_bop_seed11, cache_dir=tmp_path)
    t1 = time.perf_counter()
    second = build_pairs(tiny_bop_seed11, cache_dir=tmp_path)
    t2 = time.perf_counter()
    assert not first.from_cache and second.from_cache and first.cache_path == second.cache_path
    assert t2 - t1 < 0.5 * (t1 - t0)
    for a, b in zip(first, second):
        assert torch.equal(a["source"], b["source"]) and torch.equal(a["H0"], b["H0"])
    assert str(first.report) == str(second.report)
    other = build_pairs(tiny_bop_seed11, cache_dir=tmp_path, n_source=256)
    assert not other.from_cache and other.cache_path != first.cache_path


def test_outliers_removed_and_gt_crop_is_opt_in(copy):
    paths = bop.BopPaths.from_root(copy)
    tg = bop.read_targets(copy / "test_targets_bop19.json")[0]
    scene = bop.read_scene(paths, "test", tg.scene_id)
    g = next(g for g in scene.gt[tg.im_id] if g.obj_id == tg.obj_id)
    depth_path = paths.depth("test", tg.scene_id, tg.im_id)
    depth = np.array(Image.open(depth_path))
    mask = bop_format.read_mask(paths.mask("test", tg.scene_id, tg.im_id, g.inst_id)) & (depth > 0)
    v, u = np.nonzero(mask)
    depth[v[:20], u[:20]] += 1500  # 1.5 m behind: background leaking into the mask
    Image.fromarray(depth).save(depth_path)
    pairs = build_pairs(copy, **SMALL)
    assert pairs.report.n_outlier_points >= 20
    cropped = build_pairs(copy, gt_crop=True, **SMALL)
    assert all(c["n_points"] <= p["n_points"] for c, p in zip(cropped, pairs))
    assert "GROUND-TRUTH LEAK" in build_pairs.__doc__


def _first_instance(root):
    tg = bop.read_targets(root / "test_targets_bop19.json")[0]
    scene = bop.read_scene(bop.BopPaths.from_root(root), "test", tg.scene_id)
    g = next(g for g in scene.gt[tg.im_id] if g.obj_id == tg.obj_id)
    return tg, g, sum(1 for t in bop.read_targets(root / "test_targets_bop19.json")
                      if (t.scene_id, t.im_id) == (tg.scene_id, tg.im_id))


def _check_skip(root, reason, n_expected, name_in_example=None):
    pairs = build_pairs(root, **SMALL)
    assert pairs.report.skipped == {reason: n_expected}, str(pairs.report)
    assert len(pairs) == _n_targets(root) - n_expected, "other instances must survive"
    if name_in_example:
        assert name_in_example in pairs.report.examples[reason][0]


def test_truncated_depth_png_skips_that_image(copy):
    tg, _, n_img = _first_instance(copy)
    png = bop.BopPaths.from_root(copy).depth("test", tg.scene_id, tg.im_id)
    png.write_bytes(png.read_bytes()[:100])
    _check_skip(copy, "bad_depth", n_img, png.name)


def test_missing_depth_png(copy):
    tg, _, n_img = _first_instance(copy)
    bop.BopPaths.from_root(copy).depth("test", tg.scene_id, tg.im_id).unlink()
    _check_skip(copy, "missing_depth", n_img, "missing image")


def test_truncated_mask_png(copy):
    tg, g, _ = _first_instance(copy)
    png = bop.BopPaths.from_root(copy).mask("test", tg.scene_id, tg.im_id, g.inst_id)
    png.write_bytes(png.read_bytes()[:60])
    _check_skip(copy, "bad_mask", 1, png.name)


def test_depth_mask_size_mismatch(copy):
    tg, g, _ = _first_instance(copy)
    png = bop.BopPaths.from_root(copy).mask("test", tg.scene_id, tg.im_id, g.inst_id)
    Image.fromarray(np.full((240, 320), 255, np.uint8)).save(png)
    _check_skip(copy, "size_mismatch", 1, "(240, 320)")


def test_empty_mask(copy):
    tg, g, _ = _first_instance(copy)
    png = bop.BopPaths.from_root(copy).mask("test", tg.scene_id, tg.im_id, g.inst_id)
    Image.fromarray(np.zeros((480, 640), np.uint8)).save(png)
    _check_skip(copy, "empty_mask", 1)


def test_nan_intrinsics_skip_that_image(copy):
    tg, _, n_img = _first_instance(copy)
    path = copy / f"test/{tg.scene_id:06d}/scene_camera.json"
    cams = json.loads(path.read_text())
    cams[str(tg.im_id)]["cam_K"][0] = float("nan")
    path.write_text(json.dumps(cams))
    _check_skip(copy, "bad_intrinsics", n_img, "scene_camera.json")


def test_missing_scene_gt_raises_naming_it(copy):
    (copy / "test/000001/scene_gt.json").unlink()
    with pytest.raises(bop_format.BopFormatError, match="scene_gt.json"):
        build_pairs(copy, **SMALL)


def test_too_few_points(tiny_bop_seed11):
    pairs = build_pairs(tiny_bop_seed11, min_points=10**7, **SMALL)
    assert len(pairs) == 0 and pairs.report.skipped["too_few_points"] == _n_targets(tiny_bop_seed11)


# ---- PairDataset ----------------------------------------------------------------------------

def test_dataset_without_augmentation_is_the_stored_pairs(test_pairs):
    ds = PairDataset(test_pairs, n_source=256)
    s = ds[2]
    assert torch.equal(s["source"], test_pairs[2]["source"][:256])
    assert torch.equal(s["H0"], test_pairs[2]["H0"]) and len(ds) == len(test_pairs)
    batch = next(iter(DataLoader(ds, batch_size=4)))
    assert batch["source"].shape == (4, 256, 3) and batch["H0"].shape == (4, 4, 4)


def test_augmentation_keeps_H0_consistent(test_pairs):
    ds = PairDataset(test_pairs, n_source=256, n_model=512, seed=1,
                     augment=Augment(resample=True, jitter_std=0.0, recentre=True))
    for i in range(len(ds)):
        s, ref = ds[i], test_pairs[i]
        # every augmented point is a stored point, shifted by the new centring
        delta = s["source_centroid"] - ref["source_centroid"]
        d = torch.cdist(s["source"] + delta, ref["source"],
                        compute_mode="donot_use_mm_for_euclid_dist").min(1).values
        assert d.max() < 1e-6
        torch.testing.assert_close(transform_points(s["H0"], s["source"]),
                                   transform_points(ref["H0"], s["source"] + delta), atol=1e-6,
                                   rtol=0)
        back = H0_to_cam_T_m2c(s["H0"].double(), s["source_centroid"].double())
        torch.testing.assert_close(back.float(), ref["cam_T_m2c"], atol=1e-5, rtol=0)
        assert s["source"].mean(0).abs().max() < 1e-6 and s["model"].shape == (512, 3)
    assert torch.equal(ref["source"], test_pairs[len(ds) - 1]["source"]), "stored data modified"


def test_augmentation_is_seeded_per_epoch(test_pairs):
    ds = PairDataset(test_pairs, n_source=256, augment=Augment(jitter_std=0.002), seed=3)
    a, b = ds[0]["source"], ds[0]["source"]
    ds.set_epoch(1)
    c = ds[0]["source"]
    assert torch.equal(a, b) and not torch.equal(a, c)
    with pytest.raises(ValueError, match="asked for"):
        PairDataset(test_pairs, n_source=10_000)


# ---- issue 11: cache key and corrupt caches -------------------------------------------------

CACHED = {"n_source": 64, "n_model": 128}


def _first_files(root):
    """Paths of the first target's depth, mask and model files."""
    tg, g, _ = _first_instance(root)
    paths = bop.BopPaths.from_root(root)
    return {"depth": paths.depth("test", tg.scene_id, tg.im_id),
            "mask": paths.mask("test", tg.scene_id, tg.im_id, g.inst_id),
            "model": paths.model(tg.obj_id)}


def _bump_mtime(path):
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))


EDITS = {
    "scene_camera_touched": lambda root: _bump_mtime(root / "test/000001/scene_camera.json"),
    "depth_deleted": lambda root: _first_files(root)["depth"].unlink(),
    "mask_deleted": lambda root: _first_files(root)["mask"].unlink(),
    "model_touched": lambda root: _bump_mtime(_first_files(root)["model"]),
    "model_deleted": lambda root: _first_files(root)["model"].unlink(),
    "mask_chmod": lambda root: _first_files(root)["mask"].chmod(0o600),
}


@pytest.mark.parametrize("edit", EDITS)
def test_cache_key_sees_every_input_file(copy, tmp_path, edit):
    first = build_pairs(copy, cache_dir=tmp_path / "cache", **CACHED)
    assert build_pairs(copy, cache_dir=tmp_path / "cache", **CACHED).from_cache
    EDITS[edit](copy)
    after = build_pairs(copy, cache_dir=tmp_path / "cache", **CACHED)
    assert not after.from_cache and after.cache_path != first.cache_path


@pytest.mark.parametrize("name, reason", [("mask", "missing_mask"), ("depth", "missing_depth"),
                                          ("model", "bad_model")])
def test_transient_skip_is_not_cached_for_good(copy, tmp_path, name, reason):
    file = _first_files(copy)[name]
    aside = tmp_path / "aside"
    shutil.move(file, aside)
    broken = build_pairs(copy, cache_dir=tmp_path / "cache", **CACHED)
    assert reason in broken.report.skipped
    assert build_pairs(copy, cache_dir=tmp_path / "cache", **CACHED).from_cache  # still cached
    shutil.move(aside, file)  # restored: the key changes, the skip is gone
    fixed = build_pairs(copy, cache_dir=tmp_path / "cache", **CACHED)
    assert fixed.cache_path != broken.cache_path and not fixed.from_cache
    assert fixed.report.skipped == {} and len(fixed) == _n_targets(copy)


def _truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


CORRUPTIONS = {
    "truncated": _truncate,
    "empty": lambda path: path.write_bytes(b""),
    "text": lambda path: path.write_text("not a zip"),
    "no_report": lambda path: np.savez(path, source=np.zeros(3)),
    "foreign_report": lambda path: np.savez(path, report=np.array('{"bogus": 1}')),
}


@pytest.mark.parametrize("corrupt", CORRUPTIONS)
def test_corrupt_cache_warns_once_and_is_rebuilt(tiny_bop_seed11, tmp_path, corrupt):
    first = build_pairs(tiny_bop_seed11, cache_dir=tmp_path, **CACHED)
    CORRUPTIONS[corrupt](first.cache_path)
    with pytest.warns(UserWarning) as caught:
        again = build_pairs(tiny_bop_seed11, cache_dir=tmp_path, **CACHED)
    ours = [w for w in caught if "pair cache" in str(w.message)]
    assert len(ours) == 1 and str(first.cache_path) in str(ours[0].message)
    assert "\n" not in str(ours[0].message) and "rebuilding" in str(ours[0].message)
    assert not again.from_cache and len(again) == len(first)
    assert torch.equal(again[0]["source"], first[0]["source"])
    rewritten = build_pairs(tiny_bop_seed11, cache_dir=tmp_path, **CACHED)
    assert rewritten.from_cache  # the rebuilt cache was written and reads back


# ---- issue 11: targets, scene_gt_info, rotations --------------------------------------------

def _edit_json(path, fn):
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def test_duplicate_targets_count_once_and_are_reported(copy):
    targets = copy / "test_targets_bop19.json"
    n_unique = _n_targets(copy)
    _edit_json(targets, lambda t: t.extend([dict(t[0]), {**t[1], "inst_count": 2}]))
    pairs = build_pairs(copy, **SMALL)
    assert len(pairs) == n_unique and pairs.report.skipped == {"duplicate_target": 2}
    keys = [(s["scene_id"], s["im_id"], s["inst_id"]) for s in pairs]
    assert len(set(keys)) == len(keys)
    assert len(pairs) + sum(pairs.report.skipped.values()) == _n_targets(copy)  # raw entries
    first, second = pairs.report.examples["duplicate_target"]
    assert f"target {n_unique}: scene 1 image 0 obj 1 (inst_count 1) repeats target 0 " in first
    assert "(inst_count 2) repeats target 1 (inst_count 1)" in second
    assert "skipped duplicate_target: 2" in str(pairs.report)


@pytest.mark.parametrize("inst_count", [-1, 0, 1.5, None])
def test_bad_inst_count_is_reported(copy, inst_count):
    def bad(t):
        t[0]["inst_count"] = inst_count

    _edit_json(copy / "test_targets_bop19.json", bad)
    pairs = build_pairs(copy, **SMALL)
    assert pairs.report.skipped == {"bad_target": 1}, str(pairs.report)
    assert len(pairs) == _n_targets(copy) - 1
    assert f"target 0: scene 1 image 0 obj 1: inst_count {inst_count!r}" in str(pairs.report)


def test_missing_scene_gt_info_is_noted(copy):
    (copy / "test/000001/scene_gt_info.json").unlink()
    pairs = build_pairs(copy, **SMALL)
    assert len(pairs) == _n_targets(copy) and all(np.isnan(s["visib_fract"]) for s in pairs)
    assert pairs.report.notes == {"no_scene_gt_info": 1} and pairs.report.skipped == {}
    assert "note no_scene_gt_info: 1" in str(pairs.report)
    assert "000001/scene_gt_info.json missing" in str(pairs.report)


def _set_first_rotation(root, fn):
    tg, g, _ = _first_instance(root)

    def edit(gt):
        entry = gt[str(tg.im_id)][g.inst_id]
        entry["cam_R_m2c"] = fn(np.array(entry["cam_R_m2c"])).tolist()

    _edit_json(root / f"test/{tg.scene_id:06d}/scene_gt.json", edit)
    return tg, g


def test_near_rotation_projected_in_pairs(copy, test_pairs):
    scale = 1.0115 ** (1 / 3)  # TUD-L: det(cam_R_m2c) up to 1.0115
    tg, g = _set_first_rotation(copy, lambda R: R * scale)
    pairs = build_pairs(copy, cache=False)
    rep = pairs.report
    assert rep.notes == {"rotation_projected_to_SO3": 1}
    assert rep.max_rot_deviation == pytest.approx(np.sqrt(3) * (scale**2 - 1))
    assert f"image {tg.im_id} instance {g.inst_id}" in rep.max_rot_deviation_at
    assert "largest cam_R_m2c deviation ||R^T R - I||_F = 0.0133" in str(rep)
    for a, b in zip(pairs, test_pairs):  # the projection is the stored rotation again
        torch.testing.assert_close(a["H0"], b["H0"], atol=1e-6, rtol=0)
        R = a["H0"][:3, :3].double()
        torch.testing.assert_close(R.T @ R, torch.eye(3, dtype=torch.float64), atol=1e-6, rtol=0)
    assert "largest" not in str(test_pairs.report)  # exact rotations: nothing to say


def test_no_rotation_raises_in_pairs(copy):
    tg, g = _set_first_rotation(copy, lambda R: np.zeros_like(R))
    with pytest.raises(bop_format.BopFormatError,
                       match=rf"scene_gt.json \(image {tg.im_id}, instance {g.inst_id}\): cam_R_m2c "
                             "is no rotation"):
        build_pairs(copy, **SMALL)


def test_pair_config_keeps_the_cache_key_of_the_keyword_settings():
    from minireg.data.pair_config import PairConfig
    # the settings part of the cache key, as build_pairs wrote it before PairConfig existed
    assert json.dumps(PairConfig(obj_ids={3, 1}, n_source=64).key(), sort_keys=True) == (
        '{"gt_crop": false, "min_points": 32, "min_valid_px": 100, "min_visib_fract": 0.5, '
        '"n_model": 1024, "n_source": 64, "obj_ids": [1, 3], "outlier_factor": 1.0, '
        '"scene_ids": null, "seed": 0}')
    assert PairConfig(obj_ids=[], scene_ids=()).key()["obj_ids"] is None  # empty = no selection


def test_build_pairs_takes_a_config_or_keywords_alike(tiny_bop_seed11):
    from minireg.data.pair_config import PairConfig
    by_kw = build_pairs(tiny_bop_seed11, seed=5, **SMALL)
    config = PairConfig(n_source=128, n_model=256, seed=1)
    by_config = build_pairs(tiny_bop_seed11, "test", "test_targets_bop19.json", config, seed=5,
                            cache=False)
    assert by_kw.params == by_config.params
    assert all(torch.equal(a["source"], b["source"]) for a, b in zip(by_kw, by_config, strict=True))
    assert config.seed == 1  # frozen: the override made a copy


def test_build_pairs_rejects_a_bad_config_or_unknown_setting(tiny_bop_seed11):
    with pytest.raises(TypeError, match=r"config must be a PairConfig or None, got int"):
        build_pairs(tiny_bop_seed11, "test", "test_targets_bop19.json", 512)
    with pytest.raises(TypeError, match=r"unknown setting\(s\) \['crop'\]"):
        build_pairs(tiny_bop_seed11, crop=True, cache=False)


def test_two_processes_writing_one_cache_do_not_collide(tmp_path, monkeypatch):
    """Two trainings started together build the same cache: while one writes, the other finishes
    and renames; the first must still land its own complete file (it once renamed a shared temp
    file the other had already moved away: FileNotFoundError)."""
    from minireg.data import pair_cache
    from minireg.data.pair_config import PairReport

    path, arrays, report = tmp_path / "pairs.npz", {"x": np.arange(3)}, PairReport()
    savez, pids = np.savez, iter([101, 202])
    monkeypatch.setattr(pair_cache.os, "getpid", lambda: next(pids))

    def savez_while_another_writer_finishes(file, **kw):
        savez(file, **kw)
        monkeypatch.setattr(pair_cache.np, "savez", savez)
        pair_cache.save_cache(path, arrays, report)  # the other process, start to finish

    monkeypatch.setattr(pair_cache.np, "savez", savez_while_another_writer_finishes)
    pair_cache.save_cache(path, arrays, report)
    with np.load(path) as z:
        assert z["x"].tolist() == [0, 1, 2]
    assert [p.name for p in tmp_path.iterdir()] == ["pairs.npz"]  # no temp file left behind
