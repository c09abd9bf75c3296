"""What :func:`~minireg.data.pairs.build_pairs` takes and gives: its settings and its results.

* :class:`PairConfig`: how annotated instances become pairs (every field is in the cache key).
* :class:`PairReport`: every skipped or filtered instance, by reason, with a few examples.
* :class:`PairSet`: the samples, the report, the parameters and where they were cached.

Import them from here (:mod:`.pairs` holds only the builder).
"""

from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from . import bop_format

_N_EXAMPLES = 3


@dataclass(frozen=True)
class PairConfig:
    """How :func:`~minireg.data.pairs.build_pairs` turns annotated instances into pairs (every
    field is in the cache key).

    Attributes:
        n_source, n_model: N source and M model points.
        seed: drives every random choice.
        obj_ids, scene_ids: optional selections (any iterable of ints; stored sorted as tuples).
        min_points: fewer cleaned source points -> skipped.
        min_visib_fract, min_valid_px: training filters (``targets=None``): visible fraction and
            valid depth pixels in ``mask_visib``.
        outlier_factor: drop points with ``|z - median z| > outlier_factor * diameter``.
        gt_crop: the reference code's crop to the ground-truth box inflated 2x. Off by default:
            it is a GROUND-TRUTH LEAK (it uses the annotated pose to clean the test input).
    """

    n_source: int = 512
    n_model: int = 1024
    seed: int = 0
    obj_ids: tuple | None = None
    scene_ids: tuple | None = None
    min_points: int = 32
    min_visib_fract: float = 0.5
    min_valid_px: int = 100
    outlier_factor: float = 1.0
    gt_crop: bool = False

    def __post_init__(self):
        for name in ("obj_ids", "scene_ids"):
            ids = getattr(self, name)
            object.__setattr__(self, name, tuple(sorted(ids)) if ids else None)

    @classmethod
    def build(cls, config=None, **overrides):
        """``config`` (default: the defaults) with ``overrides`` replaced.

        Raises:
            TypeError: ``config`` is not a ``PairConfig``, or an override names no field.
        """
        if config is None:
            config = cls()
        elif not isinstance(config, cls):
            raise TypeError(f"build_pairs: config must be a PairConfig or None, got "
                            f"{type(config).__name__} ({config!r}); pass settings by keyword")
        unknown = sorted(set(overrides) - {f.name for f in fields(cls)})
        if unknown:
            raise TypeError(f"build_pairs: unknown setting(s) {unknown}; PairConfig has "
                            f"{[f.name for f in fields(cls)]}")
        return replace(config, **overrides)

    def key(self):
        """The settings as the cache-key dict (id selections as sorted lists, as before)."""
        out = asdict(self)
        for name in ("obj_ids", "scene_ids"):
            out[name] = list(out[name]) if out[name] else None
        return out


@dataclass
class PairReport:
    """Bookkeeping of :func:`~minireg.data.pairs.build_pairs`. ``skipped``: data problems
    (reason -> count; a target entry that is a duplicate or has a bad ``inst_count`` counts
    once); ``filtered``: instances excluded by a selection rule; ``notes``: facts about kept data (reason -> count, e.g. a missing
    ``scene_gt_info.json`` per scene, rotations projected onto SO(3)); ``examples``: a few ``where``
    strings per reason; ``n_resampled``: sources drawn with replacement; ``n_outlier_points``: points
    dropped; ``max_rot_deviation``: the largest ``||R^T R - I||_F`` of a stored ``cam_R_m2c`` among
    the instances considered, at ``max_rot_deviation_at``."""

    n_kept: int = 0
    skipped: dict = field(default_factory=dict)
    filtered: dict = field(default_factory=dict)
    examples: dict = field(default_factory=dict)
    n_resampled: int = 0
    n_outlier_points: int = 0
    notes: dict = field(default_factory=dict)
    max_rot_deviation: float = 0.0
    max_rot_deviation_at: str = ""

    def count(self, reason, where, filtered=False, n=1, table=None):
        """Add ``n`` to ``reason`` in ``table`` (default: ``filtered`` or ``skipped``)."""
        if table is None:
            table = self.filtered if filtered else self.skipped
        table[reason] = table.get(reason, 0) + n
        ex = self.examples.setdefault(reason, [])
        if len(ex) < _N_EXAMPLES:
            ex.append(str(where))

    def note(self, reason, where):
        self.count(reason, where, table=self.notes)

    def rotation(self, deviation, where):
        """Record one instance's rotation deviation (a note when it was projected onto SO(3))."""
        if deviation > bop_format.ROT_EXACT:
            self.note("rotation_projected_to_SO3", f"{where}: ||R^T R - I||_F = {deviation:.3g}")
        if deviation > self.max_rot_deviation:
            self.max_rot_deviation, self.max_rot_deviation_at = deviation, str(where)

    def __str__(self):
        head = (f"{self.n_kept} pairs kept; {self.n_resampled} sources drawn with replacement; "
                f"{self.n_outlier_points} outlier points removed")
        lines = [head]
        for title, table in (("skipped", self.skipped), ("filtered", self.filtered),
                             ("note", self.notes)):
            for reason, n in sorted(table.items()):
                lines.append(f"  {title} {reason}: {n}  e.g. {self.examples[reason][0]}")
        if self.max_rot_deviation > bop_format.ROT_EXACT:
            lines.append(f"  largest cam_R_m2c deviation ||R^T R - I||_F = "
                         f"{self.max_rot_deviation:.3g} at {self.max_rot_deviation_at}")
        return "\n".join(lines)


@dataclass
class PairSet:
    """The result of :func:`~minireg.data.pairs.build_pairs`: ``samples`` (list of sample dicts)
    and ``report``.
    Indexable and iterable over the samples."""

    samples: list
    report: PairReport
    params: dict
    cache_path: Path | None = None
    from_cache: bool = False

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        return self.samples[i]

    def __iter__(self):
        return iter(self.samples)
