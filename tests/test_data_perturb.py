"""Sensor and mask perturbations (minireg.data.perturb): each does what its name says."""

import json
from collections import Counter

import numpy as np
import pytest

from minireg.data import perturb
from minireg.data.bop_format import read_depth_mm, read_mask
from minireg.data.pairs import build_pairs


def _image(depth_mm=1000.0):
    """A 60 x 80 image: one object (a 30 x 40 block at ``depth_mm``) on a background 300 mm
    behind it; its visible mask."""
    depth = np.full((60, 80), depth_mm + 300.0)
    mask = np.zeros((60, 80), bool)
    mask[15:45, 20:60] = True
    depth[mask] = depth_mm
    return depth, {0: mask}


def _run(name, depth, masks, seed=0):
    return perturb.perturb_image(name, depth, masks, np.random.default_rng(seed))


def test_noise_scales_the_renders_sigma():
    depth, masks = _image(1000.0)  # the render's sigma at 1 m: 1 mm * (1 / 0.5)^2 = 4 mm
    for name, k in (("depth noise x2", 2.0), ("depth noise x3", 3.0)):
        noisy, same = _run(name, depth, masks)
        extra = (noisy - depth)[masks[0]].std()
        assert extra == pytest.approx(4.0 * np.sqrt(k * k - 1), rel=0.1), name
        assert same is masks
    flat, _ = _run("flat noise 3 mm", depth, masks)
    assert (flat - depth).std() == pytest.approx(3.0, rel=0.1)


def test_quantised_depth_is_a_multiple_of_the_step():
    depth, masks = _image(1001.3)
    out, _ = _run("quantised 2 mm", depth, masks)
    assert np.allclose(out % 2.0, 0.0) and np.abs(out - depth).max() <= 1.0


def test_missing_blobs_remove_at_least_the_fraction():
    depth, masks = _image()
    out, _ = _run("missing blobs 10%", depth, masks)
    lost = ((out == 0) & masks[0]).sum() / masks[0].sum()
    assert 0.10 <= lost < 0.5
    assert np.array_equal(out[out > 0], depth[out > 0])  # the rest is untouched


def test_masks_eroded_dilated_and_shifted():
    depth, masks = _image()
    area = masks[0].sum()
    assert _run("mask eroded 2 px", depth, masks)[1][0].sum() == 26 * 36 < area
    assert _run("mask dilated 3 px", depth, masks)[1][0].sum() > area
    moved = _run("mask shifted 2 px", depth, masks)[1][0]
    assert moved.sum() == area and not np.array_equal(moved, masks[0])
    ys, xs = np.nonzero(moved)
    assert abs(ys.mean() - 29.5) + abs(xs.mean() - 39.5) <= 3  # moved by about 2 px
    assert np.array_equal(_run("mask dilated 3 px", depth, masks)[0], depth)


def test_flying_pixels_only_at_depth_edges_and_between_the_sides():
    depth, masks = _image()
    out, _ = _run("flying pixels", depth, masks)
    changed = out != depth
    assert changed.any()
    edge = np.zeros_like(changed)
    edge[14:46, 19:61] = True
    edge[16:44, 21:59] = False  # a one-pixel ring on each side of the block's outline
    assert not (changed & ~edge).any()
    assert ((out[changed] > 1000.0) & (out[changed] < 1300.0)).all()


def test_box_occluder_sits_in_front_inside_the_mask():
    depth, masks = _image()
    out, same = _run("box occluder in the mask", depth, masks)
    front = out == 1000.0 - 60.0
    share = front.sum() / masks[0].sum()
    assert 0.14 <= share <= 0.31 and not (front & ~masks[0]).any()
    assert same[0] is masks[0]  # the mask keeps the occluder's pixels: it bleeds


def test_an_unknown_perturbation_is_named():
    with pytest.raises(KeyError, match="no perturbation 'rain'; perturbations: depth noise x2"):
        _run("rain", *_image())


def test_perturb_split_writes_a_bop_split_the_pair_builder_reads(tiny_bop_seed3, tmp_path):
    targets = "test_targets_bop19.json"
    out = perturb.perturb_split(tiny_bop_seed3, tmp_path / "dilated", "test", "mask dilated 3 px",
                                targets=targets)
    clean = build_pairs(tiny_bop_seed3, split="test", targets=targets, progress=False)
    dilated = build_pairs(out, split="test", targets=targets, progress=False)
    assert len(dilated.samples) == len(clean.samples) > 0
    scene = min((tiny_bop_seed3 / "test").iterdir()).name
    before = read_mask(tiny_bop_seed3 / "test" / scene / "mask_visib" / "000000_000000.png")
    after = read_mask(out / "test" / scene / "mask_visib" / "000000_000000.png")
    assert after.sum() > before.sum() and (after | ~before).all()
    same = read_depth_mm(out / "test" / scene / "depth" / "000000.png", 1.0)
    assert np.array_equal(same, read_depth_mm(tiny_bop_seed3 / "test" / scene / "depth" /
                                              "000000.png", 1.0))


def test_draw_wide_covers_every_family_and_the_val_tables_sizes():
    """Over many images every family is drawn, some images get none and some several, and the
    sizes the val table measures (noise x2 and x3, masks by 2-3 px, 10% blobs, 2 mm steps) lie
    inside the drawn ranges."""
    rng = np.random.default_rng(0)
    draws = [[f"{family} {size}" for family, size, _ in perturb.draw_wide(rng)]
             for _ in range(400)]
    families = {family for _ in range(400) for family, _, _ in perturb.draw_wide(rng)}
    assert families == {"mask eroded", "mask dilated", "mask shifted", "box occluder in the mask",
                        "missing blobs", "flying pixels", "depth noise", "flat noise",
                        "quantised"}
    sizes = [len(labels) for labels in draws]
    assert min(sizes) == 0 and max(sizes) >= 4
    noise = [float(lb.split("x")[-1]) for labels in draws for lb in labels if "depth noise" in lb]
    assert min(noise) < 2.0 and max(noise) > 3.0
    pixels = {int(lb.split()[2]) for labels in draws for lb in labels if lb.startswith("mask")}
    assert pixels == {1, 2, 3}


def test_widen_split_perturbs_each_image_its_own_way_and_reports_it(tiny_bop_seed3, tmp_path):
    split = "train_synt"
    report = perturb.widen_split(tiny_bop_seed3, tmp_path / "wide", split, seed=1)
    saved = json.loads((tmp_path / "wide" / f"{split}_widened.json").read_text())
    assert report["images"] == len(saved["per_image"]) == 2
    drawn = [family for image in saved["per_image"].values() for family, _ in image]
    assert report["applied"] == dict(sorted(Counter(drawn).items()))
    assert report["untouched"] == sum(not image for image in saved["per_image"].values())
    clean = build_pairs(tiny_bop_seed3, split=split, targets=None, progress=False)
    wide = build_pairs(tmp_path / "wide", split=split, targets=None, progress=False)
    assert len(wide.samples) + sum(wide.report.skipped.values()) == len(clean.samples) + sum(
        clean.report.skipped.values())
    again = perturb.widen_split(tiny_bop_seed3, tmp_path / "again", split, seed=1)
    assert again == report  # each image draws from (seed, scene, image)
    for image in saved["per_image"]:
        scene, stem = image.split("/")
        a, b = (read_depth_mm(root / split / scene / "depth" / f"{stem}.png", 1.0)
                for root in (tmp_path / "wide", tmp_path / "again"))
        assert np.array_equal(a, b)
