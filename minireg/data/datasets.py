"""The datasets minireg trains and evaluates on: one entry each, the only place a dataset is named.

An entry says what Table 1 calls the dataset, where its pairs come from (a real BOP download under
``--root``, or the project's own renders of the benchmark's objects when there is none), which BOP
folder holds its real training images, and which shipped checkpoints belong to it (the folder
under ``minireg/checkpoints/``). A new dataset is one :class:`DatasetEntry` in :data:`DATASETS`.
"""

from dataclasses import dataclass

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
    """

    name: str
    label: str
    real_train_split: str | None
    render: str | None
    checkpoints: str

    def pairs(self, split="test", root=None, **build_pairs_kwargs):
        """A ``PairSet`` of ``split`` (``train``, ``val``, ``test``): from the BOP folder ``root``
        if given, else from the render (generated on first use)."""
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

        return load_bop_synth(self.render, split, progress=False, **build_pairs_kwargs)

    def title(self, real):
        """Table 1's column title: the label, or what the render is when not ``real``."""
        if self.render == "minireg-synth" or real:
            return self.label
        return f"{self.label} (render)"


DATASETS = {
    "synth": DatasetEntry("synth", "minireg-synth", None, "minireg-synth", ""),
    "tudl": DatasetEntry("tudl", "TUD-L", "train_real", "tudl", "tudl"),
    "lm": DatasetEntry("lm", "LINEMOD", "train_pbr", None, "lmo"),
    "lmo": DatasetEntry("lmo", "Occluded-LINEMOD", "train_pbr", "lmo", "lmo"),
}


def get_dataset(name):
    """The :class:`DatasetEntry` called ``name``; ``ValueError`` listing the names otherwise."""
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; choose from {sorted(DATASETS)}")
    return DATASETS[name]
