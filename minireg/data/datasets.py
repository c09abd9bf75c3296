"""The datasets minireg trains and evaluates on: one entry each, the only place a dataset is named.

An entry says what Table 1 calls the dataset, where its pairs come from (a real BOP download under
``--root``, or the project's own renders of the benchmark's objects when there is none), which BOP
folder holds its real training images, and which shipped checkpoints belong to it (the folder
under ``minireg/checkpoints/``). A new dataset is one :class:`DatasetEntry` in :data:`DATASETS`.
"""

import json
from dataclasses import dataclass, field

from .bop import BopPaths
from .pairs import build_pairs


@dataclass(frozen=True)
class DatasetEntry:
    """One dataset.

    Attributes:
        name: the CLI name (``--dataset``).
        label: Table 1's column title for real data.
        real_train_split: BOP folder of the real training images (``train_real``, ``train_pbr``).
        render: the :mod:`~minireg.data.bop_synth` render used when no BOP folder is given
            (``None``: a real download is required), or ``"minireg-synth"``.
        checkpoints: folder of its shipped checkpoints under ``minireg/checkpoints`` (``""``: the
            top level, minireg-synth's).
        objects: ``{obj_id: name}`` of the benchmark's objects, for tables and titles (empty
            where the data names them itself, as minireg-synth's stamp does).
        diameters_mm: ``{obj_id: diameter}`` of the BOP release's ``models_info.json``: how a
            folder given as this dataset is recognised (:meth:`folder_problem`).
    """

    name: str
    label: str
    real_train_split: str | None
    render: str | None
    checkpoints: str
    objects: dict = field(default_factory=dict, compare=False)
    diameters_mm: dict = field(default_factory=dict, compare=False)

    def folder_problem(self, root):
        """Why the BOP folder ``root`` is not this dataset, or ``None``: an object of its
        ``models_info.json`` that this dataset lacks, or whose diameter differs by more than 1%
        (an LM-O folder given as TUD-L, say). ``None`` too when the file is missing or unreadable
        (the BOP readers then say so, naming it)."""
        if not self.diameters_mm:
            return None
        path = BopPaths.from_root(root).models_dir / "models_info.json"
        try:
            info = {int(k): float(v["diameter"]) for k, v in json.loads(path.read_text()).items()}
        except (OSError, ValueError, TypeError, KeyError, AttributeError):
            return None
        ours = self.diameters_mm
        foreign = sorted(o for o, d in info.items()
                         if o not in ours or abs(d - ours[o]) > 0.01 * ours[o])
        if not foreign:
            return None
        return (f"{root} is not {self.label}: objects {foreign} of {path} are not {self.label}'s "
                f"(its objects {sorted(ours)}, diameters {ours} mm); pick its --dataset")

    def pairs(self, split="test", root=None, wide=False, **build_pairs_kwargs):
        """A ``PairSet`` of ``split`` (``train``, ``val``, ``test``): from the BOP folder ``root``
        if given, else from the render (generated on first use); ``wide``: from the render's
        widened copy (:func:`~minireg.data.bop_synth.ensure_wide`)."""
        if wide and (root is not None or self.render in (None, "minireg-synth")):
            raise ValueError(f"wide: only the BOP renders have a widened copy, not "
                             f"{root or self.label}")
        if root is not None:
            targets = "test_targets_bop19.json" if split == "test" else None
            bop_split = self.real_train_split if split == "train" else split
            return build_pairs(root, split=bop_split, targets=targets, **build_pairs_kwargs)
        if self.render is None:
            raise ValueError(f"dataset {self.name!r} has no render: give the BOP folder (root)")
        if self.render == "minireg-synth":
            from .synthetic import MINIREG_SYNTH_VAL, load_minireg_synth

            if split == "val":
                return load_minireg_synth("test", benchmark=MINIREG_SYNTH_VAL, progress=False,
                                          **build_pairs_kwargs)
            return load_minireg_synth(split, progress=False, **build_pairs_kwargs)
        from .bop_synth import load_bop_synth

        return load_bop_synth(self.render, split, progress=False, wide=wide, **build_pairs_kwargs)

    def title(self, real):
        """Table 1's column title: the label, or what the render is when not ``real``."""
        if self.render == "minireg-synth" or real:
            return self.label
        return f"{self.label} (render)"


TUDL_OBJECTS = {1: "dragon", 2: "frog", 3: "watering can"}
LM_OBJECTS = {1: "ape", 2: "benchvise", 3: "bowl", 4: "camera", 5: "can", 6: "cat", 7: "cup",
              8: "driller", 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher", 13: "iron",
              14: "lamp", 15: "phone"}

#: The objects' diameters in the BOP releases' ``models_info.json`` (mm), LM-O's being LM's.
TUDL_DIAMETERS_MM = {1: 430.31, 2: 175.7, 3: 352.36}
LM_DIAMETERS_MM = {1: 102.1, 2: 247.51, 3: 167.35, 4: 172.49, 5: 201.4, 6: 154.55, 7: 124.26,
                   8: 261.47, 9: 109.0, 10: 164.63, 11: 175.89, 12: 145.54, 13: 278.08, 14: 282.6,
                   15: 212.36}

DATASETS = {
    "synth": DatasetEntry("synth", "minireg-synth", None, "minireg-synth", ""),
    "tudl": DatasetEntry("tudl", "TUD-L", "train_real", "tudl", "tudl", objects=TUDL_OBJECTS,
                         diameters_mm=TUDL_DIAMETERS_MM),
    "lm": DatasetEntry("lm", "LINEMOD", "train_pbr", "lm", "lmo", objects=LM_OBJECTS,
                       diameters_mm=LM_DIAMETERS_MM),
    "lmo": DatasetEntry("lmo", "Occluded-LINEMOD", "train_pbr", "lmo", "lmo", objects=LM_OBJECTS,
                        diameters_mm=LM_DIAMETERS_MM),
}

#: ``train --data NAME`` (and a recipe's ``data``): the project's renders of a dataset's objects,
#: no download needed, as the dataset whose render they are.
RENDERS = {"synth": "synth", "tudl-synth": "tudl", "lmo-synth": "lmo",
           "tudl-synth-wide": "tudl", "lmo-synth-wide": "lmo"}
#: The renders whose training images are widened (each perturbed its own way: sensor noise, mask
#: errors, missing blobs, flying pixels, occluders in the mask; :func:`~minireg.data.perturb.
#: draw_wide`); their val and test splits are the clean ones, where settings are chosen.
WIDE_RENDERS = ("tudl-synth-wide", "lmo-synth-wide")


def get_dataset(name):
    """The :class:`DatasetEntry` called ``name``; ``ValueError`` listing the names otherwise."""
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; choose from {sorted(DATASETS)}")
    return DATASETS[name]


def _per_object(samples, n, positions):
    """Of each object's ``L`` samples (in their order), those at ``positions(L)`` if ``L > n``,
    else all; the kept samples in their original order. ``n=None`` keeps everything."""
    if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
        raise ValueError(f"n (samples per object) must be a positive int or None, got {n!r}")
    if n is None:
        return list(samples)
    rows = {}
    for i, sample in enumerate(samples):
        rows.setdefault(int(sample["obj_id"]), []).append(i)
    kept = [i for r in rows.values() for i in (r if len(r) <= n else [r[p] for p in positions(len(r))])]
    return [samples[i] for i in sorted(kept)]


def first_per_object(samples, n):
    """A stratified subset: the first ``n`` samples of each object, in their original order.

    A BOP test split lists its targets scene by scene, and a TUD-L scene shows one object, so its
    first N pairs are often all one object; this keeps every object. ``n=None`` keeps everything.
    On a render (poses drawn independently per image) the first ``n`` are a random draw; on
    real data, whose scenes are video sequences, see :func:`spread_per_object`.

    Args:
        samples: a sequence of pair dicts, each with an ``"obj_id"``.
        n: samples kept per object (a positive int) or ``None``.
    Returns:
        the kept samples (a list), in the order they had in ``samples``.
    """
    return _per_object(samples, n, lambda L: range(n))


def spread_per_object(samples, n):
    """As :func:`first_per_object`, but the ``n`` samples of each object are evenly spaced.

    Of an object's ``L`` samples, those at positions ``floor((j + 1/2) L / n)``, ``j = 0..n-1``,
    are kept, so the subset covers the whole list. Real BOP test scenes are recorded sequences
    (TUD-L's one per object), where the first ``n`` targets are neighbouring frames of one
    stretch of motion; evenly spaced ones sample the whole sequence.
    """
    return _per_object(samples, n, lambda L: ((2 * j + 1) * L // (2 * n) for j in range(n)))


def repeat_objects(samples, repeats):
    """Each pair of object ``o`` listed ``repeats[o]`` times (others once), in the original order.

    An epoch then holds more pairs of the objects that need them (a PairDataset draws fresh
    points and noise for every copy). ``ValueError`` names a listed object with no pairs.

    Args:
        samples: a sequence of pair dicts, each with an ``"obj_id"``.
        repeats: ``{obj_id: copies}``, copies a positive int.
    Returns:
        a list of the samples (the same dicts, not copies).
    """
    present = {int(s["obj_id"]) for s in samples}
    for obj, copies in repeats.items():
        if int(obj) not in present:
            raise ValueError(f"repeat_objects: object {obj} has no pairs here "
                             f"(objects present: {sorted(present)})")
        if isinstance(copies, bool) or not isinstance(copies, int) or copies < 1:
            raise ValueError(f"repeat_objects: copies of object {obj} must be a positive int, "
                             f"got {copies!r}")
    counts = {int(o): c for o, c in repeats.items()}
    return [s for s in samples for _ in range(counts.get(int(s["obj_id"]), 1))]
