"""Recipes: every shipped checkpoint as data, and the one function that grows it again.

A :class:`Recipe` says what a checkpoint is trained on (``data``: a render or minireg-synth), the
settings of its :class:`~minireg.train.TrainConfig` and points per pair, and its ordered
:class:`Stage` s: each one training run that starts from the weights the stage before kept,
changes some settings (a learning rate, the first-step fraction, repeated objects, ...), runs a
number of epochs, and keeps one of them by its ``keep`` rule:

- ``"last"``: the final weights;
- ``"val"``: the kept epoch (``epochNNN.pt``) with the highest mean of the four Table 1 fractions
  (5 deg, 10 deg, 1 cm, 2 cm) on the data's **val** split (never test).

:func:`run_recipe` (``minireg train --recipe NAME``) runs the stages in order in ``OUT/stageK``,
each resumable (kill it, run the same command: it goes on where it stopped), then exports the
kept weights as ``OUT/NAME.pt`` with its card, which names the recipe, the commit and the stages
as run. Names follow the checkpoint folders (``tudl/diff-dcp``); minireg-synth's, at the top of
the folder, are ``synth/...``.

The shipped checkpoints were grown by hand, stage by stage, with budgets in wall time on a shared
CPU; their recipes transcribe those stages (their cards' ``stages``) with budgets in epochs (the
complete epochs each stage ran), so a regrown checkpoint differs from the shipped one by the
randomness of training (``docs/training.md`` says which were regrown and how they scored).
"""

import json
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from .atomic import write_text_atomic
from .checkpoint import epochs_completed, export_run_state, load_checkpoint, read_checkpoint
from .data.dataset import Augment, PairDataset
from .data.datasets import RENDERS, WIDE_RENDERS, get_dataset, repeat_objects
from .diffusion import DiffusionConfig
from .evaluate import evaluate
from .inference import Registrar
from .inference_config import InferenceConfig
from .train import TrainConfig, train

#: Training settings the stages change besides ``TrainConfig`` fields: the data's.
DATA_SETTINGS = ("repeat_object",)


@dataclass(frozen=True)
class Stage:
    """One training run of a recipe.

    Attributes:
        note: what the stage does and why, in words.
        epochs: how many epochs it trains.
        changes: settings it changes from the recipe's (``TrainConfig`` fields; ``net_kwargs``
            entries are merged; ``repeat_object``: ``{obj_id: copies}``).
        keep: which weights go on to the next stage: ``"last"`` or ``"val"`` (module docstring).
    """

    note: str
    epochs: int
    changes: dict = field(default_factory=dict)
    keep: str = "last"

    def __post_init__(self):
        if self.keep not in ("last", "val"):
            raise ValueError(f"stage {self.note!r}: keep must be 'last' or 'val', got {self.keep!r}")


@dataclass(frozen=True)
class Recipe:
    """A checkpoint's whole training: data, settings, points per pair, stages, export options.

    Attributes:
        name: ``dataset/checkpoint`` (``"tudl/diff-dcp"``, ``"synth/dcp"``).
        data: the training data: ``"synth"``, ``"tudl-synth"`` or ``"lmo-synth"``.
        settings: ``TrainConfig`` fields (``surrogate``, ``mode``, ``net_kwargs``, ...; the
            ``diffusion`` entry a dict of :class:`~minireg.diffusion.DiffusionConfig` fields).
        points: ``{"n_source", "n_model"}`` per training pair (``None``: all).
        stages: the :class:`Stage` s, in order.
        export: settings chosen on val that change no weight: ``net_options`` of the exported
            network, ``inference`` (fields of its card's
            :class:`~minireg.inference_config.InferenceConfig`, e.g. ``{"schedule": "linear"}``).
    """

    name: str
    data: str
    settings: dict
    stages: tuple
    points: dict = field(default_factory=lambda: {"n_source": None, "n_model": None})
    export: dict = field(default_factory=dict)

    @property
    def checkpoint(self):
        """The shipped checkpoint's name (:func:`~minireg.checkpoint.checkpoint_path`)."""
        return self.name.removeprefix("synth/")

    def config(self, stage, **overrides):
        """The ``TrainConfig`` of stage ``stage`` (an index), with ``overrides`` (budgets, init)."""
        changes = {k: v for k, v in self.stages[stage].changes.items() if k not in DATA_SETTINGS}
        settings = {**self.settings, **changes}
        settings["net_kwargs"] = {**self.settings.get("net_kwargs", {}),
                                  **changes.get("net_kwargs", {})}
        settings["diffusion"] = DiffusionConfig(**settings.get("diffusion", {}))
        return TrainConfig(**settings, epochs=self.stages[stage].epochs, **overrides)

    def repeats(self, stage):
        """``{obj_id: copies}`` of the stage's training pairs (empty: each pair once)."""
        return dict(self.stages[stage].changes.get("repeat_object", {}))


# ---- the table --------------------------------------------------------------------------------

def _synth(name, surrogate, mode, epochs, export=None, **diffusion):
    """minireg-synth's recipes (Table 1's synthetic rows, Table 2's retrained ablations): one
    stage, the DCP/RPMNet protocol's 256 / 512 points, translation noise 0.025 m."""
    return Recipe(name, "synth", {"surrogate": surrogate, "mode": mode,
                                  "diffusion": {"gamma_trans": 0.025, **diffusion}},
                  (Stage("from scratch", epochs),), points={"n_source": 256, "n_model": 512},
                  export=export or {})


#: The synthetic RPMNet rows run at the paper's 512 / 1024 points, chosen on val (their cards).
_PAPER_POINTS = {"inference": {"n_source": 512, "n_model": 1024}}


_DCP = {"surrogate": "dcp", "match_weight": 0.1, "share_models": True,
        "net_kwargs": {"features": "hist+xyz"}}
_RPMNET = {"surrogate": "rpmnet", "match_weight": 1.0, "share_models": True,
           "net_kwargs": {"features": "hist+xyz", "radius": None, "context_heads": 2}}
_FIRST_STEP = {"first_step_fraction": 0.5}  # half the diffused pairs at t = T, Alg. 2's first step
_ONE_SIZE = {"net_kwargs": {"model_radius": 0.1}}  # every object's clouds at RMS radius 0.1 m
_FROG_TWICE = {"repeat_object": {2: 2}}  # TUD-L's frog (obj 2), the object that failed

RECIPES = {r.name: r for r in (
    _synth("synth/dcp", "dcp", "plain", 12),
    _synth("synth/diff-dcp", "dcp", "diffusion", 12),
    _synth("synth/rpmnet", "rpmnet", "plain", 14, export=_PAPER_POINTS),
    _synth("synth/diff-rpmnet", "rpmnet", "diffusion", 14, export=_PAPER_POINTS),
    _synth("ablation/diff-dcp-cosine-T50", "dcp", "diffusion", 12, schedule="cosine", T=50),
    _synth("ablation/diff-dcp-cosine-T100", "dcp", "diffusion", 12, schedule="cosine", T=100),
    _synth("ablation/diff-dcp-linear-T200", "dcp", "diffusion", 12, schedule="linear", T=200),
    Recipe("tudl/dcp", "tudl-synth", {**_DCP, "mode": "plain"}, (Stage("from scratch", 18),)),
    Recipe("tudl/diff-dcp", "tudl-synth", {**_DCP, "mode": "diffusion"}, (
        Stage("from scratch", 18),
        Stage("the first reverse step drawn for half the pairs", 11, _FIRST_STEP),
        Stage("every object at one size", 10, {**_FIRST_STEP, **_ONE_SIZE}),
        Stage("the frog's pairs twice, Alg. 1's uniform t", 6, {**_ONE_SIZE, **_FROG_TWICE},
              keep="val"),
        Stage("the same at a lower learning rate", 6,
              {**_ONE_SIZE, **_FROG_TWICE, "lr": 3e-4}, keep="val"),
    ), export={"inference": {"schedule": "linear"}}),
    # Stage 2: on val after stage 1 the frog is 0.00 at 5 degrees (dragon 0.64, can 0.13), so the
    # frog's pairs twice, as the Diff- recipes' stage that lifted their frog, at the lower rate
    # that lifted LM-O's plain RPMNet; each epoch scored on val.
    Recipe("tudl/rpmnet", "tudl-synth", {**_RPMNET, "mode": "plain"}, (
        Stage("from scratch", 6),
        Stage("the frog's pairs twice at a lower learning rate", 10,
              {**_FROG_TWICE, "lr": 3e-4}, keep="val"),
        Stage("the same again (stage 2's val score still rose at its last epoch)", 6,
              {**_FROG_TWICE, "lr": 3e-4}, keep="val"),
    )),
    Recipe("tudl/diff-rpmnet", "tudl-synth", {**_RPMNET, "mode": "diffusion"}, (
        Stage("from scratch", 6),
        Stage("the first reverse step drawn for half the pairs", 7, _FIRST_STEP),
        Stage("the frog's pairs twice, Alg. 1's uniform t", 6, _FROG_TWICE, keep="val"),
        Stage("the same at a lower learning rate", 8, {**_FROG_TWICE, "lr": 3e-4}, keep="val"),
    ), export={"net_options": {"num_iter_reverse": 5}}),
    Recipe("lmo/dcp", "lmo-synth", {**_DCP, "mode": "plain"}, (Stage("from scratch", 11),)),
    Recipe("lmo/diff-dcp", "lmo-synth", {**_DCP, "mode": "diffusion"}, (
        Stage("from scratch", 11),
        Stage("the first reverse step drawn for half the pairs", 8, _FIRST_STEP),
        Stage("every object at one size", 7, {**_FIRST_STEP, **_ONE_SIZE}, keep="val"),
        Stage("the same at a lower learning rate", 5, {**_FIRST_STEP, **_ONE_SIZE, "lr": 3e-4},
              keep="val"),
    ), export={"inference": {"schedule": "linear"}}),
    # Table 1's LM-O RPMNet rows (both shipped): the plain row trains as the TUD-L one, longer,
    # then on at a lower learning rate (its val score still rose at epoch 10), each kept epoch
    # chosen on val; the Diff- row takes TUD-L's Diff-RPMNet stages on LM's objects in clutter
    # (docs/training-log.md).
    Recipe("lmo/rpmnet", "lmo-synth", {**_RPMNET, "mode": "plain"}, (
        Stage("from scratch", 10, keep="val"),
        Stage("the same at a lower learning rate", 6, {"lr": 3e-4}, keep="val"),
    )),
    Recipe("lmo/diff-rpmnet", "lmo-synth", {**_RPMNET, "mode": "diffusion"}, (
        Stage("from scratch", 10, keep="val"),
        Stage("the first reverse step drawn for half the pairs", 6, _FIRST_STEP, keep="val"),
        Stage("the same at a lower learning rate", 4, {**_FIRST_STEP, "lr": 3e-4}, keep="val"),
    ), export={"net_options": {"num_iter_reverse": 5}}),
)}


def get_recipe(name):
    """The recipe ``name``; ``KeyError`` listing the recipes otherwise."""
    if name not in RECIPES:
        raise KeyError(f"no recipe {name!r}; recipes: {', '.join(RECIPES)}")
    return RECIPES[name]


# ---- running one ------------------------------------------------------------------------------

def training_set(recipe, stage, limit=None, seed=0):
    """The stage's training pairs as a :class:`~minireg.data.dataset.PairDataset` (fresh points,
    noise and augmentation every epoch); ``limit``: only the first pairs (a smoke run)."""
    wide = recipe.data in WIDE_RENDERS
    samples = list(get_dataset(RENDERS[recipe.data]).pairs("train", wide=wide).samples)[:limit]
    if recipe.repeats(stage):
        samples = repeat_objects(samples, recipe.repeats(stage))
    return PairDataset(samples, **recipe.points, augment=Augment(), seed=seed)


def _val_scores(recipe, runs, progress):
    """``{file name: mean of the four fractions}`` of each run state in ``runs`` on val."""
    val = list(get_dataset(RENDERS[recipe.data]).pairs("val").samples)
    scores = {}
    for path in runs:
        net, diffusion, card = load_checkpoint(path)
        if recipe.export.get("net_options"):
            net = net.with_options(**recipe.export["net_options"])
        config = InferenceConfig.from_card(card, diffusion).replace(**recipe.export.get("inference", {}))
        method = Registrar(net, diffusion, config)
        s = evaluate({path.name: method}, val, progress=progress).summary(path.name)
        scores[path.name] = sum(s[k] for k in ("re_5deg", "re_10deg", "te_1cm", "te_2cm")) / 4
    return scores


def _commit():
    """The git commit of this checkout (``+dirty`` with local changes), or ``None``."""
    here = Path(__file__).parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, text=True,
                              capture_output=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "."], cwd=here, text=True,
                               capture_output=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("+dirty" if dirty else "")


def _note_commit(begun):
    """Record in ``begun`` (a stage's ``begun.json``) the commit this run of the stage trains
    with: ``commit`` is the first, ``commits`` every one in order (a stage resumed after a code
    change trained with both)."""
    seen = json.loads(begun.read_text()) if begun.exists() else {"commit": _commit()}
    commits = seen.setdefault("commits", [seen["commit"]])
    if commits[-1] != (now := _commit()):
        commits.append(now)
    write_text_atomic(begun, json.dumps(seen))


def run_recipe(name, out_dir, progress=True, device=None, limit=None):
    """Grow the checkpoint of recipe ``name`` in ``out_dir``; returns the exported card.

    Stage ``k`` trains in ``out_dir/stage{k}`` (resumed if its ``last.pt`` is there) and, once
    done, writes ``kept.json`` (the weights kept and, for ``keep="val"``, every kept epoch's val
    score); a stage with ``kept.json`` is not run again. The kept weights of the last stage are
    exported as ``out_dir/{checkpoint}.pt`` with its card (``recipe``: its name, the commit at
    export, and each stage as run: the commit it began at and every commit it trained at, its
    ``train_config`` and the epochs its kept weights completed).
    ``limit``: train on the first pairs only (a smoke run; the card says so).
    """
    recipe = get_recipe(name)
    out_dir = Path(out_dir)
    command = f"minireg train --recipe {name} --out {out_dir}"
    init, stages = None, []
    for k, stage in enumerate(recipe.stages, start=1):
        folder = out_dir / f"stage{k}"
        kept_file = folder / "kept.json"
        begun = folder / "begun.json"  # the code a stage trained with: every commit it ran at
        if not kept_file.exists():
            folder.mkdir(parents=True, exist_ok=True)
            _note_commit(begun)
            config = recipe.config(k - 1, init=init, keep_epochs=stage.keep == "val",
                                   checkpoint_minutes=5.0)
            dataset = training_set(recipe, k - 1, limit)
            print(f"recipe {name}, stage {k}/{len(recipe.stages)} ({stage.note}): "
                  f"{config.epochs} epochs on {len(dataset)} pairs of {recipe.data} in {folder}",
                  file=sys.stderr)
            data = {"dataset": recipe.data, "split": "train", "pairs": len(dataset),
                    "augment": True}  # pairs as listed per epoch (repeated objects counted)
            if recipe.repeats(k - 1):
                data["repeat_objects"] = {str(o): n for o, n in recipe.repeats(k - 1).items()}
            provenance = {"data": data, "points": dict(recipe.points), "command": command}
            train(config, dataset, out_dir=folder, resume=(folder / "last.pt").exists(),
                  device=device, progress=progress, provenance=provenance)
            kept = {"file": "last.pt"}
            if stage.keep == "val":
                runs = sorted(folder.glob("epoch[0-9][0-9][0-9].pt"))
                scores = _val_scores(recipe, runs, progress)
                kept = {"file": max(scores, key=scores.get), "val_mean": scores}
            write_text_atomic(kept_file, json.dumps(kept, indent=1))
        kept = json.loads(kept_file.read_text())
        init = str(folder / kept["file"])
        run = read_checkpoint(Path(init))["run_state"]
        began = json.loads(begun.read_text()) if begun.exists() else {"commit": None}
        log = run["log"]
        stages.append({"stage": k, "note": stage.note, "changes": _plain(stage.changes),
                       "epochs": stage.epochs, "kept": kept, "begun_at_commit": began["commit"],
                       "trained_at_commits": began.get("commits", [began["commit"]]),
                       "epochs_completed": epochs_completed(log),
                       "train_config": log["config"],
                       "wall_minutes": round(log["wall_s"] / 60, 2)})
    card_extra = {"recipe": {"name": name, "commit": _commit(), "stages": stages,
                             **({"limit": limit} if limit else {})}}
    path = out_dir / f"{Path(recipe.checkpoint).name}.pt"
    card = export_run_state(init, path, net_options=recipe.export.get("net_options"),
                            inference=recipe.export.get("inference"))
    card.update(card_extra)
    write_text_atomic(path.with_suffix(".json"), json.dumps(card, indent=1) + "\n")
    return card


def _plain(changes):
    """A stage's changes as JSON-able data (object ids as strings)."""
    return json.loads(json.dumps(changes, default=str))
