"""Synthetic renders of the real BOP objects with real BOP pose statistics: ``tudl`` and ``lmo``.

The object models are BOP's own (a models folder found by :func:`.models.bop_models_dir`), copied
byte-identically with their ids into the render's ``models/``, so a pair builder reads exactly what
a BOP download has. Poses come from a :class:`.render.ViewSphere` (TUD-L's real test poses:
rotations 81-180 degrees from the identity, camera 0.57-2.0 m, every azimuth, elevations -22..87
degrees in the model frame), with :class:`.render.Occluders` on some images.

Splits: ``train`` (folder ``train_synt``, every instance, the training filters of
:func:`.pairs.build_pairs`), ``val`` (folder ``val``, targets ``val_targets_bop19.json``) and
``test`` (folder ``test``, ``test_targets_bop19.json``); each split's images come from
``image_rng(seed, split folder, scene, image)`` (:mod:`.render_bop`), so the splits are independent
draws. Val and test targets are the first ``targets_per_obj`` instances of each target object
(image order) with ``visib_fract >= min_target_visib``.
"""

import hashlib
import json
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

from . import bop_format
from .models import bop_models_dir, load_bop_objects
from .pairs import build_pairs
from .paths import data_dir
from .render import Camera, Occluders, SceneLayout, SynthConfig, ViewSphere
from .render_bop import split_lock, write_camera, write_models, write_split
from .synthetic import TRAIN_SPLIT, config_meta

SPLITS = {"train": TRAIN_SPLIT, TRAIN_SPLIT: TRAIN_SPLIT, "val": "val", "test": "test"}
TARGETS = {"val": "val_targets_bop19.json", "test": "test_targets_bop19.json"}


@dataclass(frozen=True)
class BopSynthSpec:
    """One render of BOP models.

    Attributes:
        name: folder under ``data_dir()``. dataset: whose models (``"tudl"``, ``"lmo"`` -> LM's).
        obj_ids: BOP ids rendered. target_obj_ids: objects of the val/test targets.
        targets_per_obj: val/test targets per object (first ones in image order).
        one_object_per_scene: scene ``k`` shows only ``obj_ids[k - 1]`` (TUD-L's test layout);
            then every split has ``len(obj_ids)`` scenes.
        train_size, val_size, test_size: ``(scenes, images per scene)``.
        seed: base seed of every split. config: camera, sensor and layout.
    """

    name: str
    dataset: str
    obj_ids: tuple
    target_obj_ids: tuple
    targets_per_obj: int
    one_object_per_scene: bool
    train_size: tuple
    val_size: tuple
    test_size: tuple
    seed: int
    config: SynthConfig = field(default_factory=SynthConfig)

    def size(self, split_dir):
        sizes = {TRAIN_SPLIT: self.train_size, "val": self.val_size, "test": self.test_size}
        return sizes[split_dir]


LM_CAMERA = Camera(640, 480, 572.4114, 573.57043, 325.2611, 242.04899)
LM_IDS = (1, 2, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15)  # LM without 3 (bowl), as in BOP
LMO_TARGET_IDS = (1, 5, 6, 8, 9, 10, 11, 12)

#: TUD-L: one object per image, TUD-L's camera, 0.6-2.0 m, elevations -25..90 deg, any roll,
#: occluders on 30% of the images; targets visib >= 0.7 (BOP'19 TUD-L), 100 per object.
TUDL_SYNTH = BopSynthSpec(
    "minireg-tudl-synth", "tudl", (1, 2, 3), (1, 2, 3), 100, True,
    train_size=(3, 2000), val_size=(3, 140), test_size=(3, 140), seed=2027,
    config=SynthConfig(layout=SceneLayout(
        objects_per_image=(1, 1), min_target_visib=0.7,
        view=ViewSphere(elevation_deg=(-25.0, 90.0), distance_m=(0.6, 2.0)),
        occluders=Occluders(probability=0.3))))

#: LM-O: 3-6 of LM's 14 objects per image, clustered so that they occlude each other, LM's camera,
#: 0.6-1.2 m, elevations 5..90 deg (above the table), any roll, occluders on 30% of the images;
#: val/test targets only the LM-O eight (visib >= 0.1, BOP's rule), 50 per object.
LMO_SYNTH = BopSynthSpec(
    "minireg-lmo-synth", "lmo", LM_IDS, LMO_TARGET_IDS, 50, False,
    train_size=(15, 100), val_size=(1, 260), test_size=(1, 260), seed=2028,
    config=SynthConfig(camera=LM_CAMERA, layout=SceneLayout(
        objects_per_image=(3, 6), min_target_visib=0.1,
        view=ViewSphere(elevation_deg=(5.0, 90.0), distance_m=(0.6, 1.2)),
        occluders=Occluders(probability=0.3))))

#: LINEMOD (the LM block of Table 1): one of LM's 14 objects per scene and image, LM's camera,
#: 0.6-1.35 m and elevations -10..90 deg (LM's test sequences share LM-O's set-up, whose targets
#: lie at 0.69-1.32 m and 11-71 deg, 5-95%, -14..88 deg in all), any roll, occluders on 20% of the
#: images (LM's targets are seldom hidden); targets visib >= 0.1 (BOP's rule), 30 per object.
#: No training split of its own: as in the paper, LM's networks learn from LM's objects in clutter,
#: the LM-O render's training split (its checkpoints serve both blocks).
LM_SYNTH = BopSynthSpec(
    "minireg-lm-synth", "lm", LM_IDS, LM_IDS, 30, True,
    train_size=(14, 2), val_size=(14, 40), test_size=(14, 40), seed=2029,
    config=SynthConfig(camera=LM_CAMERA, layout=SceneLayout(
        objects_per_image=(1, 1), min_target_visib=0.1,
        view=ViewSphere(elevation_deg=(-10.0, 90.0), distance_m=(0.6, 1.35)),
        occluders=Occluders(probability=0.2))))

BOP_SYNTH = {"tudl": TUDL_SYNTH, "lm": LM_SYNTH, "lmo": LMO_SYNTH}


def _spec(name):
    if isinstance(name, BopSynthSpec):
        return name
    for key, spec in BOP_SYNTH.items():
        if name in (key, spec.name):
            return spec
    raise ValueError(f"unknown BOP render {name!r}; choose one of {sorted(BOP_SYNTH)}")


def _split_dir(split):
    if split not in SPLITS:
        raise ValueError(f"BOP renders have splits 'train' ({TRAIN_SPLIT!r}), 'val' and 'test', "
                         f"got {split!r}")
    return SPLITS[split]


def _models_fingerprint(models_dir, obj_ids):
    """``{file name: sha256}`` of ``models_info.json`` and the rendered PLYs (content, not path)."""
    names = ["models_info.json"] + [f"obj_{i:06d}.ply" for i in obj_ids]
    out = {}
    for n in names:
        path = Path(models_dir) / n
        if not path.is_file():
            raise bop_format.BopMissingFile(f"missing model file: {path}")
        out[n] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def select_targets(targets, obj_ids, per_obj):
    """The first ``per_obj`` targets of each object in ``obj_ids`` (in the given order)."""
    counts, out = {}, []
    for t in targets:
        if t["obj_id"] in obj_ids and counts.get(t["obj_id"], 0) < per_obj:
            counts[t["obj_id"]] = counts.get(t["obj_id"], 0) + 1
            out.append(t)
    return out


def _render(spec, root, sdir, models_dir, fingerprint, progress):
    objects = load_bop_objects(models_dir, spec.obj_ids)
    root.mkdir(parents=True, exist_ok=True)
    write_camera(root, spec.config.camera, spec.config.noise.depth_scale)
    models_stamp = root / "models.minireg.json"  # pair caches are keyed on models_info.json
    if not models_stamp.exists() or json.loads(models_stamp.read_text()) != fingerprint:
        write_models(root, objects)
        bop_format.write_json(models_stamp, fingerprint)
    n_scenes, n_images = spec.size(sdir)
    scene_objects = None
    if spec.one_object_per_scene:
        if n_scenes != len(objects):
            raise ValueError(f"{spec.name}: one object per scene needs {len(objects)} scenes in "
                             f"{sdir}, got {n_scenes}")
        scene_objects = {s: [s - 1] for s in range(1, n_scenes + 1)}
    targets = write_split(root, sdir, objects, n_scenes, n_images, spec.seed, spec.config,
                          progress, scene_objects=scene_objects)
    if sdir in TARGETS:
        targets = select_targets(targets, set(spec.target_obj_ids), spec.targets_per_obj)
        counts = {o: sum(t["obj_id"] == o for t in targets) for o in spec.target_obj_ids}
        if short := {o: n for o, n in counts.items() if n < spec.targets_per_obj}:
            warnings.warn(f"{spec.name} {sdir}: objects {short} have fewer than "
                          f"{spec.targets_per_obj} targets (render more images)", stacklevel=3)
        bop_format.write_json(root / TARGETS[sdir], targets)


def ensure_bop_synth(name, split="test", models_dir=None, progress=True, root=None):
    """Render one split of a BOP render on first use; return the dataset root.

    Args:
        name: ``"tudl"`` / ``"lmo"`` (or ``"minireg-tudl-synth"`` ...), or a :class:`BopSynthSpec`.
        split: ``"train"`` (folder ``train_synt``), ``"val"`` or ``"test"``; only it is rendered.
        models_dir: the BOP models (default: :func:`.models.bop_models_dir` search).
        root: default ``data_dir() / spec.name``.
    Returns:
        ``Path`` of the BOP dataset root. A stamp ``{split}.minireg.json`` records the spec and
        the models' SHA-256; a changed spec or changed model files render the split again.
    """
    spec, sdir = _spec(name), _split_dir(split)
    mdir = bop_models_dir(spec.dataset, models_dir)
    root = Path(root).expanduser().resolve() if root else data_dir() / spec.name
    fingerprint = _models_fingerprint(mdir, spec.obj_ids)
    meta = {"spec": config_meta(spec), "split": sdir, "models": fingerprint}
    stamp = root / f"{sdir}.minireg.json"  # written last: the split is complete
    if stamp.exists() and json.loads(stamp.read_text()) == meta:
        return root
    with split_lock(root, sdir):  # another process may be rendering it: wait, then look again
        if not (stamp.exists() and json.loads(stamp.read_text()) == meta):
            _render(spec, root, sdir, mdir, fingerprint, progress)
            bop_format.write_json(stamp, meta)
    return root


#: The version of :func:`.perturb.draw_wide` a widened copy was drawn with (in its stamp; a new
#: draw, a new version, and the copies are drawn again).
WIDE_VERSION = 1


def ensure_wide(name, split="train", models_dir=None, progress=True, root=None, seed=0):
    """The widened copy of one split of a BOP render (:func:`.perturb.widen_split`: each image's
    depth and masks perturbed its own way), drawn on first use beside the render as
    ``{root}-wide``; returns its root. Its stamp records the render's stamp, ``WIDE_VERSION`` and
    ``seed``, and the report (images, and how many got each perturbation family)."""
    from .perturb import widen_split

    clean = ensure_bop_synth(name, split, models_dir, progress, root)
    sdir = _split_dir(split)
    wide = clean.with_name(clean.name + "-wide")
    meta = {"render": json.loads((clean / f"{sdir}.minireg.json").read_text()),
            "wide_version": WIDE_VERSION, "seed": seed}
    stamp = wide / f"{sdir}.minireg.json"

    def current():
        return stamp.exists() and {k: v for k, v in json.loads(stamp.read_text()).items()
                                   if k != "report"} == meta

    if not current():
        with split_lock(wide, sdir):
            if not current():
                if progress:
                    print(f"widening {clean.name}/{sdir} into {wide.name} (each image perturbed "
                          "its own way)")
                report = widen_split(clean, wide, sdir, seed=seed, targets=TARGETS.get(sdir))
                bop_format.write_json(stamp, {**meta, "report": report})
    return wide


def load_bop_synth(name, split="test", models_dir=None, progress=True, root=None, wide=False,
                   **build_pairs_kwargs):
    """``build_pairs`` on a BOP render (rendered if needed): val / test use their BOP'19-style
    targets, train every annotated instance with the training filters. ``wide``: on the split's
    widened copy (:func:`ensure_wide`) instead."""
    if wide:
        root = ensure_wide(name, split, models_dir, progress, root)
    else:
        root = ensure_bop_synth(name, split, models_dir, progress, root)
    sdir = _split_dir(split)
    build_pairs_kwargs.setdefault("targets", TARGETS.get(sdir))
    return build_pairs(root, split=sdir, **build_pairs_kwargs)


def tiny_spec(name, n_images=2, camera_scale=1.0, **changes):
    """A spec of ``name`` with ``n_images`` images per scene in every split and the camera scaled
    by ``camera_scale`` (resolution and focal lengths): quick renders for tests and previews."""
    spec = _spec(name)
    cam = spec.config.camera
    if camera_scale != 1.0:
        cam = Camera(round(cam.width * camera_scale), round(cam.height * camera_scale),
                     cam.fx * camera_scale, cam.fy * camera_scale, cam.cx * camera_scale,
                     cam.cy * camera_scale)
    sizes = {k: (getattr(spec, k)[0], n_images) for k in ("train_size", "val_size", "test_size")}
    return replace(spec, name=f"{spec.name}-tiny", config=replace(spec.config, camera=cam),
                   **{**sizes, **changes})
