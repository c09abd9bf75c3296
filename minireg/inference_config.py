"""How a trained surrogate registers: one frozen :class:`InferenceConfig`, stored in its card.

Every inference setting lives here, and nowhere else: the reverse steps (Alg. 2; 1 = one network
call from the identity, the plain rows), the kind of the fresh inference schedule, the mean or a
sample (Eq. 12 or Eq. 9), the points per cloud, the starts. A checkpoint's card stores the
settings chosen for it on val as ``"inference"`` (:meth:`InferenceConfig.to_card`), and
:meth:`~minireg.inference.Registrar.from_checkpoint` runs them, with any field overridden by name.

A training run state has no card: its settings are those it trained with
(:meth:`InferenceConfig.from_training`): the paper's reverse process for ``diffusion`` mode, one
call otherwise, at its training points.

Network options that change no weight (RPMNet's ``num_iter_reverse``) are part of the network's
config, not of this one: they are set once with ``with_options`` and stored with the weights.
"""

import numbers
from dataclasses import asdict, dataclass, fields, replace

from .geometry import check_count, check_integer
from .schedules import SCHEDULE_KINDS
from .starts import check_starts


@dataclass(frozen=True)
class InferenceConfig:
    """The settings of a :class:`~minireg.inference.Registrar`.

    Args:
        steps: reverse steps, an integer >= 1 (1: a single network call from the identity).
        schedule: ``None`` (a fresh ``steps``-step schedule of the kind the network was trained
            with, as the reference code builds it) or the kind of that fresh schedule,
            ``"cosine"`` or ``"linear"`` (chosen on val).
        deterministic: Eq. 12's mean (True) or Eq. 9's sample.
        seed: seed of the noise of a sampled reverse process.
        n_source, n_model: if given (integers >= 1), the first ``n`` points of each cloud are used
            (stored clouds are random draws already); ``None``: all points.
        starts: registrations per pair from the scan turned by each of
            :func:`~minireg.starts.start_rotations` (one of :data:`~minireg.starts.STARTS`; 1: the
            paper's single start); the best-fitting pose is kept.
        fit_truncation: the cap (metres, > 0) of that fit error (:func:`~minireg.starts.fit_error`).
        model_cache_size: encoded model clouds kept between calls (an integer >= 0; 0: none).
        refine_iters: point-to-plane ICP steps from the kept pose (:func:`minireg.icp.icp`; an
            integer >= 0; 0: none, the paper's pipeline).
        refine_max_dist: that ICP's match gate in metres (> 0).
        refine_starts: with ``starts`` > 1 and ``refine_iters``, refine every start's pose and
            keep the best fit after ICP (False: keep the best fit before it, refine that one).
        accept_fit: with ``starts`` > 1, first register from the identity start alone (then ICP,
            if ``refine_iters``) and keep that pose for every pair whose fit error is at most
            this many metres; only the others run all ``starts``, and each keeps the better fit
            of its two poses. ``None`` (default): every pair runs every start. Not in the paper;
            chosen on val (``tests/benchmarks/bench_cascade.py``).
        refine_turns_deg: with ``refine_iters``, after ICP turn the kept pose by plus and minus
            this many degrees about each axis through the moved scan's centroid
            (:func:`~minireg.starts.local_turns`: six more poses), refine each by ICP and keep the
            best fit of the seven: a local search for the ICP minimum next to the one it stopped
            in. ``0`` (default): none. Not in the paper; chosen on val
            (``tests/benchmarks/bench_turns.py``).
    """

    steps: int = 5
    schedule: str | None = None
    deterministic: bool = True
    seed: int = 0
    n_source: int | None = None
    n_model: int | None = None
    starts: int = 1
    fit_truncation: float = 0.02
    model_cache_size: int = 8
    refine_iters: int = 0
    refine_max_dist: float = 0.1
    refine_starts: bool = False
    accept_fit: float | None = None
    refine_turns_deg: float = 0.0

    def __post_init__(self):
        check_count(self.steps, "steps")
        if self.schedule is not None and self.schedule not in SCHEDULE_KINDS:
            raise ValueError(f"'schedule' must be None or one of {SCHEDULE_KINDS}, "
                             f"got {self.schedule!r}")
        for name in ("deterministic", "refine_starts"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"'{name}' must be True or False, got {getattr(self, name)!r}")
        check_integer(self.seed, "seed")
        for name in ("n_source", "n_model"):
            if getattr(self, name) is not None:
                check_count(getattr(self, name), name)
        check_starts(self.starts)
        distances = ("fit_truncation", "refine_max_dist") + \
            (("accept_fit",) if self.accept_fit is not None else ())  # None: no early stop
        for name in distances:
            cap = getattr(self, name)
            if isinstance(cap, bool) or not isinstance(cap, numbers.Real) or not cap > 0:
                raise ValueError(f"'{name}' must be a number of metres > 0, got {cap!r}")
        check_integer(self.model_cache_size, "model_cache_size", 0)
        check_integer(self.refine_iters, "refine_iters", 0)
        turn = self.refine_turns_deg
        if isinstance(turn, bool) or not isinstance(turn, numbers.Real) or not 0 <= turn < 180:
            raise ValueError(f"'refine_turns_deg' must be a number of degrees in [0, 180), got "
                             f"{turn!r}")
        if turn and not self.refine_iters:
            raise ValueError(f"'refine_turns_deg' ({turn}) needs ICP: set 'refine_iters' > 0 "
                             "(each turned pose is refined before the fits are compared)")

    def replace(self, **overrides):
        """A copy with the named fields changed; ``TypeError`` naming an unknown field."""
        unknown = sorted(set(overrides) - FIELDS)
        if unknown:
            raise TypeError(f"InferenceConfig has no field(s) {unknown}; its fields are "
                            f"{sorted(FIELDS)}")
        return replace(self, **overrides)

    def to_card(self, note=None):
        """The card's ``"inference"`` entry: every field, and ``note`` (why, e.g. "chosen on val")."""
        entry = asdict(self)
        if note:
            entry["note"] = note
        return entry

    @classmethod
    def from_card(cls, card, diffusion=None):
        """The settings a checkpoint's card stores (its ``"inference"``), or, for a card without
        them (a training run state's), :meth:`from_training`.

        Raises:
            ValueError: naming the card and the field, for an entry that is not an object, has an
                unknown key, or holds a bad value.
        """
        name = card.get("name", card.get("run_state", {}).get("file", ""))
        entry = card.get("inference")
        if entry is None:
            return cls.from_training(card, diffusion)
        if not isinstance(entry, dict):
            raise ValueError(f"card {name!r}: 'inference' must be an object of InferenceConfig's "  # noqa: TRY004
                             f"fields, got {entry!r}")
        settings = {k: v for k, v in entry.items() if k != "note"}
        unknown = sorted(set(settings) - FIELDS)
        if unknown:
            raise ValueError(f"card {name!r}: 'inference' has unknown key(s) {unknown}; "
                             f"InferenceConfig's fields are {sorted(FIELDS)}")
        try:
            return cls(**settings)
        except (TypeError, ValueError) as e:
            raise ValueError(f"card {name!r}: inference: {e}") from None

    @classmethod
    def from_training(cls, card, diffusion=None):
        """The settings of a network as it trained: one call for ``plain`` and ``diffaug`` mode,
        else ``diffusion``'s ``inference_steps`` reverse steps (the paper's 5), at
        the points per cloud of its training pairs (``None``: all). ``card``: a checkpoint card
        (``mode``, ``points``) or a run state's (its log's config and provenance)."""
        log = card.get("run_state", {}).get("log", {})
        mode = card.get("mode") or log.get("config", {}).get("mode")
        points = card.get("points") or (log.get("provenance") or {}).get("points") or {}
        steps = 1 if mode in ("plain", "diffaug") else \
            diffusion.inference_steps if diffusion is not None else cls.steps
        name = card.get("name", "")
        if not isinstance(points, dict):
            raise ValueError(f"card {name!r}: points must be an object "  # noqa: TRY004
                             f"{{\"n_source\": N, \"n_model\": M}}, got {points!r}")
        try:
            return cls(steps=steps, n_source=points.get("n_source"), n_model=points.get("n_model"))
        except ValueError as e:
            raise ValueError(f"card {name!r}: points: {e}") from None


#: The names of :class:`InferenceConfig`'s fields.
FIELDS = frozenset(f.name for f in fields(InferenceConfig))
