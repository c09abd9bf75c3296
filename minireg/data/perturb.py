"""What a real sensor and a real mask do that a render does not: perturbations of BOP images.

Each perturbation takes one image's depth ``(H, W)`` in millimetres (0: no measurement), its
visible masks ``{gt_index: (H, W) bool}`` and a numpy ``Generator``, and returns perturbed
copies. They are meant one at a time, to measure how much each costs a trained registrar on val
(``tests/benchmarks/bench_perturbations.py``), and then to widen the training renders until none
costs much. :func:`perturb_split` writes a perturbed copy of a BOP split, so that the ordinary
pair builder (back-projection, crops, caches) runs on it unchanged; :func:`widen_split` writes one
whose every image draws its own perturbations (:func:`draw_wide`): the widened training renders
(``--data tudl-synth-wide``, :func:`~minireg.data.bop_synth.ensure_wide`).

The renders' own sensor model (:class:`~minireg.data.render.DepthNoise`): noise quadratic in depth,
1 mm at 0.5 m; pixels missing at grazing angles; depth quantised to 1 mm; exact masks.
"""

import json
import shutil
from collections import Counter
from functools import partial
from pathlib import Path

import numpy as np
from scipy import ndimage

from .bop_format import read_depth_mm, read_json, read_mask, write_depth, write_mask

#: The render's depth noise, sigma(z) = RENDER_SIGMA_AT_HALF_M_MM * (z / 0.5 m)^2, in mm.
RENDER_SIGMA_AT_HALF_M_MM = 1.0


def _render_sigma_mm(depth_mm):
    return RENDER_SIGMA_AT_HALF_M_MM * (depth_mm / 500.0) ** 2


def noise_times(k):
    """The render's noise scaled to ``k`` times its sigma (independent noise added on top)."""
    def perturb(depth, masks, rng):
        extra = _render_sigma_mm(depth) * np.sqrt(k * k - 1.0)
        noisy = depth + rng.standard_normal(depth.shape) * extra
        return np.where(depth > 0, noisy, 0.0), masks
    return perturb


def flat_noise(sigma_mm):
    """Noise of ``sigma_mm`` at every depth (a flat model beside the render's quadratic one)."""
    def perturb(depth, masks, rng):
        noisy = depth + rng.standard_normal(depth.shape) * sigma_mm
        return np.where(depth > 0, noisy, 0.0), masks
    return perturb


def quantised(step_mm):
    """Depth rounded to ``step_mm`` (a coarser sensor or depth scale)."""
    def perturb(depth, masks, rng):
        return np.round(depth / step_mm) * step_mm, masks
    return perturb


def blobs(fraction, radius_px=(3, 9)):
    """Measurements missing in discs (reflective or dark patches), about ``fraction`` of each
    object's visible pixels, anywhere on it (not only at grazing angles)."""
    def perturb(depth, masks, rng):
        out = depth.copy()
        h, w = depth.shape
        yy, xx = np.mgrid[:h, :w]
        for mask in masks.values():
            ys, xs = np.nonzero(mask & (depth > 0))
            if not len(ys):
                continue
            target, removed = fraction * len(ys), 0
            while removed < target:
                i, r = rng.integers(len(ys)), rng.uniform(*radius_px)
                disc = (yy - ys[i]) ** 2 + (xx - xs[i]) ** 2 <= r * r
                removed += int((disc & mask & (out > 0)).sum())
                out[disc] = 0.0
        return out, masks
    return perturb


def eroded(px):
    """Every mask shrunk by ``px`` pixels (a conservative segmentation)."""
    def perturb(depth, masks, rng):
        return depth, {k: ndimage.binary_erosion(m, iterations=px) for k, m in masks.items()}
    return perturb


def dilated(px):
    """Every mask grown by ``px`` pixels: the mask bleeds onto the background and occluders, whose
    points behind and around the object enter the scan."""
    def perturb(depth, masks, rng):
        return depth, {k: ndimage.binary_dilation(m, iterations=px) for k, m in masks.items()}
    return perturb


def shifted(px):
    """Every mask moved by ``px`` pixels in a random direction (a mask from another frame or a
    misregistered colour camera)."""
    def perturb(depth, masks, rng):
        angle = rng.uniform(0, 2 * np.pi)
        dy, dx = round(px * np.sin(angle)), round(px * np.cos(angle))
        return depth, {k: ndimage.shift(m.astype(np.uint8), (dy, dx), order=0) > 0
                       for k, m in masks.items()}
    return perturb


def flying_pixels(jump_mm=20.0, probability=0.5):
    """Pixels at depth edges (a neighbour more than ``jump_mm`` nearer or farther) replaced, with
    ``probability``, by a depth between the two sides, as time-of-flight and stereo sensors
    return there."""
    def perturb(depth, masks, rng):
        out = depth.copy()
        valid = depth > 0
        for axis in (0, 1):
            near = np.roll(depth, 1, axis=axis)
            edge = valid & (near > 0) & (np.abs(depth - near) > jump_mm)
            pick = edge & (rng.random(depth.shape) < probability)
            mix = rng.random(depth.shape)
            out[pick] = (mix * depth + (1 - mix) * near)[pick]
        return out, masks
    return perturb


def box_occluder(cover=(0.15, 0.3), in_front_mm=60.0):
    """A box edge in front of each object, covering ``cover`` of its mask's bounding box from one
    side, which the mask does not exclude (a segmentation that bleeds onto the occluder): its
    points enter the scan ``in_front_mm`` before the object."""
    def perturb(depth, masks, rng):
        out = depth.copy()
        for mask in masks.values():
            ys, xs = np.nonzero(mask & (depth > 0))
            if not len(ys):
                continue
            y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
            share = rng.uniform(*cover)
            box = np.zeros_like(mask)
            side = rng.integers(4)
            if side == 0:
                box[y0:y0 + max(1, int(share * (y1 - y0))), x0:x1] = True
            elif side == 1:
                box[y1 - max(1, int(share * (y1 - y0))):y1, x0:x1] = True
            elif side == 2:
                box[y0:y1, x0:x0 + max(1, int(share * (x1 - x0)))] = True
            else:
                box[y0:y1, x1 - max(1, int(share * (x1 - x0))):x1] = True
            front = depth[mask & (depth > 0)].min() - in_front_mm
            out[box & mask] = front
        return out, masks
    return perturb


#: The perturbations of the robustness table, by name, each alone.
PERTURBATIONS = {
    "depth noise x2": noise_times(2.0),
    "depth noise x3": noise_times(3.0),
    "flat noise 3 mm": flat_noise(3.0),
    "missing blobs 10%": blobs(0.10),
    "mask eroded 2 px": eroded(2),
    "mask dilated 3 px": dilated(3),
    "mask shifted 2 px": shifted(2),
    "quantised 2 mm": quantised(2.0),
    "flying pixels": flying_pixels(),
    "box occluder in the mask": box_occluder(),
}


def perturb_image(name, depth_mm, masks, rng):
    """``PERTURBATIONS[name]`` on one image; ``KeyError`` listing the names otherwise."""
    if name not in PERTURBATIONS:
        raise KeyError(f"no perturbation {name!r}; perturbations: {', '.join(PERTURBATIONS)}")
    depth, masks = PERTURBATIONS[name](np.asarray(depth_mm, dtype=np.float64), masks, rng)
    return np.clip(depth, 0.0, None), masks


def draw_wide(rng):
    """The perturbations one training image of a widened render gets, in the order they apply:
    each family with its own probability and a size drawn at random, so that an image gets none,
    one or several, and the val table's sizes (:data:`PERTURBATIONS`) lie inside the ranges.
    Returns ``[(family, size, perturb)]``: the family's name and the size drawn, in words."""
    out = []
    if rng.random() < 0.5:  # one mask error: a segmentation is rarely exact
        kind, px = int(rng.integers(3)), int(rng.integers(1, 4))
        name, make = (("eroded", eroded), ("dilated", dilated), ("shifted", shifted))[kind]
        out.append((f"mask {name}", f"{px} px", make(px)))
    if rng.random() < 0.2:
        out.append(("box occluder in the mask", "", box_occluder()))
    if rng.random() < 0.3:
        share = rng.uniform(0.02, 0.15)
        out.append(("missing blobs", f"{share:.0%}", blobs(share)))
    if rng.random() < 0.3:
        chance = rng.uniform(0.2, 0.8)
        out.append(("flying pixels", f"{chance:.0%}", flying_pixels(probability=chance)))
    if rng.random() < 0.6:
        k = rng.uniform(1.0, 3.5)
        out.append(("depth noise", f"x{k:.1f}", noise_times(k)))
    if rng.random() < 0.2:
        sigma = rng.uniform(0.5, 3.0)
        out.append(("flat noise", f"{sigma:.1f} mm", flat_noise(sigma)))
    if rng.random() < 0.3:
        step = float(rng.choice([1.0, 2.0]))
        out.append(("quantised", f"{step:.0f} mm", quantised(step)))
    return out


def perturb_split(src_root, dst_root, split, name, seed=0, targets=None):
    """Copy BOP split ``split`` of ``src_root`` to ``dst_root`` with every image's depth and
    visible masks perturbed by ``PERTURBATIONS[name]`` (the full masks and annotations copied as
    they are); the root's camera, models and ``targets`` file are linked or copied beside it.
    Each image draws from ``(seed, scene, image)``. Returns ``dst_root``."""
    _copy_perturbed(src_root, dst_root, split, lambda rng: [(name, "", partial(perturb_image, name))],
                    seed, targets)
    return Path(dst_root)


def widen_split(src_root, dst_root, split, seed=0, targets=None):
    """:func:`perturb_split` with each image's perturbations drawn by :func:`draw_wide` (a
    training render as varied as real sensors and masks). Returns the report: ``images``, and
    per family the number of images it was applied to (``applied``); it is also written to
    ``dst_root/{split}_widened.json`` with each image's perturbations and sizes (``per_image``)."""
    per_image = _copy_perturbed(src_root, dst_root, split, draw_wide, seed, targets)
    applied = Counter(family for drawn in per_image.values() for family, _ in drawn)
    report = {"images": len(per_image), "applied": dict(sorted(applied.items())),
              "untouched": sum(not labels for labels in per_image.values()), "seed": seed}
    (Path(dst_root) / f"{split}_widened.json").write_text(
        json.dumps({**report, "per_image": per_image}, indent=0))
    return report


def _copy_perturbed(src_root, dst_root, split, draw, seed, targets):
    """Write the perturbed copy; ``draw(rng)`` gives each image its ``[(family, size, perturb)]``.
    Returns ``{"scene/image": [[family, size], ...]}``."""
    src_root, dst_root = Path(src_root), Path(dst_root)
    camera = read_json(src_root / "camera.json")
    depth_scale = float(camera.get("depth_scale", 1.0))
    dst_root.mkdir(parents=True, exist_ok=True)
    for item in ("camera.json", "models", targets):
        if item and (src_root / item).exists() and not (dst_root / item).exists():
            (dst_root / item).symlink_to((src_root / item).resolve())
    applied = {}
    for scene in sorted(p for p in (src_root / split).iterdir() if p.is_dir()):
        out = dst_root / split / scene.name
        out.mkdir(parents=True, exist_ok=True)
        for f in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
            shutil.copy2(scene / f, out / f)
        if (scene / "mask").is_dir():
            shutil.copytree(scene / "mask", out / "mask", dirs_exist_ok=True)
        gts = json.loads((scene / "scene_gt.json").read_text())
        for im, gt in gts.items():
            image = int(im)
            stem = f"{image:06d}"
            depth = read_depth_mm(scene / "depth" / f"{stem}.png", depth_scale)
            depth = np.asarray(depth, dtype=np.float64)
            masks = {g: read_mask(scene / "mask_visib" / f"{stem}_{g:06d}.png")
                     for g in range(len(gt))}
            rng = np.random.default_rng([seed, int(scene.name), image])
            drawn = draw(rng)
            for _, _, perturb in drawn:
                depth, masks = perturb(depth, masks, rng)
                depth = np.clip(depth, 0.0, None)
            applied[f"{scene.name}/{stem}"] = [[family, size] for family, size, _ in drawn]
            write_depth(out / "depth" / f"{stem}.png",
                        np.clip(np.round(depth / depth_scale), 0, 65535).astype(np.uint16))
            for g, mask in masks.items():
                write_mask(out / "mask_visib" / f"{stem}_{g:06d}.png", mask)
    return applied
