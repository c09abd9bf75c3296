"""Renders written as BOP datasets: the models folder, ``camera.json`` and whole splits.

:func:`make_synthetic_bop` writes a complete dataset; :func:`write_split` renders one split with
:mod:`minireg.data.render` into the BOP layout (depth PNGs, full and visible masks, ``scene_gt``,
``scene_camera``, ``scene_gt_info``) and returns its test targets; :func:`write_models` writes or
copies the object models with their ids (:func:`object_ids`). Every image is drawn from its own
generator, ``numpy.random.default_rng([seed, split, scene, image])`` (:func:`image_rng`), so a
split's images do not depend on one another or on the other splits.
"""

import shutil
import warnings
import zlib
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial.distance import pdist
from tqdm.auto import tqdm

from ..atomic import exclusive_lock
from . import bop, bop_format
from .render import SynthConfig, render_image, sample_occluders, sample_poses


def object_ids(objects):
    """BOP ids of ``objects``: their ``obj_id`` when every one has it, else 1, 2, ... in order."""
    given = [o.obj_id for o in objects]
    if all(i is None for i in given):
        return list(range(1, len(objects) + 1))
    if missing := [o.name for o in objects if o.obj_id is None]:
        raise ValueError(f"objects {missing} have no obj_id while others have one")
    if len(set(given)) != len(given):
        raise ValueError(f"duplicate object ids {sorted(given)}")
    return given


def copy_models(root, objects):
    """Copy BOP models byte-identically: each object's ``source`` PLY and the ``models_info.json``
    beside it into ``root/models``, keeping their ids (what a BOP ``models.zip`` unpacks)."""
    if missing := [o.name for o in objects if o.source is None or o.obj_id is None]:
        raise ValueError(f"objects {missing} have no BOP source file or obj_id to copy")
    wrong = [str(o.source) for o in objects if Path(o.source).name != f"obj_{o.obj_id:06d}.ply"]
    if wrong:
        raise ValueError(f"model files {wrong} are not named after their objects' ids")
    folders = {Path(o.source).parent for o in objects}
    if len(folders) != 1:
        raise ValueError(f"objects come from several models folders {sorted(map(str, folders))}; "
                         "one dataset has one models_info.json")
    models = Path(root) / "models"
    models.mkdir(parents=True, exist_ok=True)
    for src in [folders.pop() / "models_info.json"] + [Path(o.source) for o in objects]:
        if not (models / src.name).exists() or not (models / src.name).samefile(src):
            shutil.copyfile(src, models / src.name)


def write_models(root, objects):
    """Write ``models/obj_{id:06d}.ply`` (mm) and ``models_info.json``; ids are 1, 2, ... in order.

    BOP models (objects with a ``source`` PLY) are instead copied unchanged with their own ids and
    ``models_info.json`` (:func:`copy_models`)."""
    if any(o.source is not None for o in objects):
        copy_models(root, objects)
        return
    models = Path(root) / "models"
    models.mkdir(parents=True, exist_ok=True)
    info = {}
    for obj_id, obj in enumerate(objects, start=1):
        mesh_mm = obj.mesh.copy()
        mesh_mm.apply_scale(1000.0)
        mesh_mm.export(models / f"obj_{obj_id:06d}.ply")
        diameter = float(pdist(mesh_mm.convex_hull.vertices).max())  # max vertex distance
        lo, size = mesh_mm.bounds[0], mesh_mm.extents
        row = {"diameter": diameter, **{f"min_{a}": float(v) for a, v in zip("xyz", lo)},
               **{f"size_{a}": float(v) for a, v in zip("xyz", size)}}
        if obj.symmetries_discrete:
            row["symmetries_discrete"] = [list(s) for s in obj.symmetries_discrete]
        if obj.symmetries_continuous:
            row["symmetries_continuous"] = [dict(s) for s in obj.symmetries_continuous]
        info[obj_id] = row
    bop_format.write_json(models / "models_info.json", info)


def image_rng(seed, split, scene_id, im_id):
    """The per-image generator: ``default_rng([seed, crc32(split), scene_id, im_id])``."""
    return np.random.default_rng([seed, zlib.crc32(split.encode()), scene_id, im_id])


def split_lock(root, split):
    """Hold ``root/.{split}.lock`` (:func:`~minireg.atomic.exclusive_lock`) for the duration: one
    process renders a split while another that wants it waits, then finds it complete. Without
    it, a second process deleted the first one's half-written split (both write
    ``.{split}.partial``) and the first then stamped an incomplete split as done."""
    return exclusive_lock(Path(root) / f".{split}.lock")


def write_split(root, split, objects, n_scenes, n_images, seed=0, config=None, progress=False,
                scene_objects=None):
    """Render ``n_scenes x n_images`` images of ``objects`` into ``root/split`` (BOP layout).

    The split is written into a temporary folder and renamed when complete (an existing one is
    replaced). ``scene_objects``: optional ``{scene_id: [object indices]}`` that scene's images
    draw from (TUD-L's one object per scene). Object ids are :func:`object_ids`. Returns the test
    targets (every instance with ``visib_fract >= min_target_visib``); occluders are no instance.
    """
    config = config or SynthConfig()
    cam, layout = config.camera, config.layout
    if not trimesh.ray.has_embree:
        warnings.warn("embreex is not installed: trimesh falls back to its numpy ray caster, "
                      "about 100x slower", stacklevel=2)
    root = Path(root)
    paths = bop.BopPaths(root / f".{split}.partial", root / "models")
    if paths.root.exists():
        shutil.rmtree(paths.root)
    meshes = [o.mesh for o in objects]
    radii = [float(np.linalg.norm(m.extents)) / 2 for m in meshes]
    ids = object_ids(objects)
    K = cam.K().reshape(-1).tolist()
    targets = []
    bar = tqdm(total=n_scenes * n_images, desc=f"render {split}", disable=not progress)
    for scene_id in range(1, n_scenes + 1):
        scene_gt, scene_cam, scene_info = {}, {}, {}
        pool = None if scene_objects is None else scene_objects[scene_id]
        for im_id in range(n_images):
            rng = image_rng(seed, split, scene_id, im_id)
            placements = sample_poses(rng, radii, cam, layout, pool)
            extra = sample_occluders(rng, placements, radii, layout.occluders)
            depth, masks, masks_visib, infos = render_image(
                meshes + [m for m, _ in extra], placements
                + [(len(meshes) + i, T) for i, (_, T) in enumerate(extra)], config, rng)
            masks, masks_visib, infos = (x[:len(placements)] for x in (masks, masks_visib, infos))
            bop_format.write_depth(paths.depth(".", scene_id, im_id), depth)
            for inst_id, (m, mv) in enumerate(zip(masks, masks_visib)):
                bop_format.write_mask(paths.mask(".", scene_id, im_id, inst_id, visib=False), m)
                bop_format.write_mask(paths.mask(".", scene_id, im_id, inst_id), mv)
            scene_gt[im_id] = [{**bop_format.pose_to_bop(T), "obj_id": ids[k]}
                               for k, T in placements]
            scene_cam[im_id] = {"cam_K": K, "depth_scale": config.noise.depth_scale}
            scene_info[im_id] = infos
            targets += [{"im_id": im_id, "inst_count": 1, "obj_id": ids[k], "scene_id": scene_id}
                        for (k, _), info in zip(placements, infos)
                        if info["visib_fract"] >= layout.min_target_visib]
            bar.update()
        sdir = paths.scene_dir(".", scene_id)
        bop_format.write_json(sdir / "scene_gt.json", scene_gt)
        bop_format.write_json(sdir / "scene_camera.json", scene_cam)
        bop_format.write_json(sdir / "scene_gt_info.json", scene_info)
    bar.close()
    final = root / split
    if final.exists():
        shutil.rmtree(final)
    paths.root.rename(final)
    return targets


def write_camera(root, camera, depth_scale):
    """Write the dataset's ``camera.json``: ``camera``'s intrinsics and ``depth_scale``."""
    cam = {**{k: getattr(camera, k) for k in ("cx", "cy", "fx", "fy", "height", "width")},
           "depth_scale": depth_scale}
    bop_format.write_json(Path(root) / "camera.json", cam)


def make_synthetic_bop(root, objects, splits, seed=0, config=None, progress=False):
    """Write a complete BOP-format dataset.

    Args:
        root: dataset folder (created).
        objects: list of :class:`SynthObject` (object ids 1, 2, ... in this order, or the BOP ids
            of objects loaded from a models folder, whose files are copied unchanged).
        splits: ``{split name: (n_scenes, n_images_per_scene)}``; the split named ``"test"`` also
            gets ``test_targets_bop19.json``.
        seed: base seed; images are fully determined by ``(seed, split, scene, image)``.
    Returns:
        ``Path`` of ``root``.
    """
    config = config or SynthConfig()
    root = Path(root).expanduser().resolve()
    root.mkdir(parents=True, exist_ok=True)
    write_camera(root, config.camera, config.noise.depth_scale)
    write_models(root, objects)
    for split, (n_scenes, n_images) in splits.items():
        targets = write_split(root, split, objects, n_scenes, n_images, seed, config, progress)
        if split == "test":
            bop_format.write_json(root / "test_targets_bop19.json", targets)
    return root
