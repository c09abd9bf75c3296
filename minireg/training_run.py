"""A training run across processes that end: its folder, its resumes, its noise stream.

A run lives in one ``--out`` folder (``last.pt``, ``log.json``, kept ``epochNNN.pt``;
:mod:`minireg.checkpoint` reads and writes them). A resume must go on with the experiment its
weights and log belong to: the same settings up to budgets (:data:`RESUMABLE_FIELDS`), the same
data (:data:`DATA_FLAGS`), and the diffusion noise the uninterrupted run would have drawn
(:func:`noise_generator`). Everything here is plain data and checks; :mod:`minireg.train` runs
the epochs.
"""

from dataclasses import asdict
from pathlib import Path

import torch

#: ``TrainConfig`` fields a resumed run may change (budgets and plumbing); any other change would
#: make the resumed run a different experiment than the one its weights and log belong to.
RESUMABLE_FIELDS = ("epochs", "max_minutes", "checkpoint_minutes", "keep_epochs", "num_workers",
                    "init")

#: What a run's provenance records of its data (``{"data": ..., "points": ...}``), by the
#: ``minireg train`` flag that sets it.
DATA_FLAGS = {("data", "dataset"): "--data", ("data", "split"): "--split",
              ("data", "pairs"): "--limit (pairs)", ("data", "repeat_objects"): "--repeat-object",
              ("data", "augment"): "--no-augment (augment)", ("points", "n_source"): "--n-source",
              ("points", "n_model"): "--n-model"}


def run_in_folder(out_dir, resume):
    """What keeps a run from writing into ``out_dir``, or ``None``: a new run (no ``resume``, or
    ``resume`` without a ``last.pt`` to resume) refuses a folder that holds another run's
    ``last.pt`` or ``epochNNN.pt``, so that a kept epoch is never one of another run's."""
    out_dir = Path(out_dir)
    last, epochs = out_dir / "last.pt", sorted(out_dir.glob("epoch[0-9][0-9][0-9].pt"))
    if resume and last.exists():
        return None
    if last.exists():
        return f"{out_dir} holds a run (last.pt): --resume continues it; a new run needs a new folder"
    if epochs:
        return (f"{out_dir} holds another run's {epochs[0].name} (and no last.pt to resume): a new "
                "run needs a new folder")
    return None


def noise_generator(seed, rank, world, saved_state=None, epoch=0, batch=0):
    """The generator of a process's diffusion noise (t and the twists of Alg. 1).

    One process: seeded by ``seed``, or resumed from ``saved_state`` (then a resumed run draws
    what the uninterrupted one would). Under DDP each rank has its own stream; only rank 0 saves
    a state, so a rank resuming at ``(epoch, batch) != (0, 0)`` starts a fresh stream of its own
    for that point, not its first epoch's draws over again.
    """
    if world == 1 and saved_state is not None:
        return torch.Generator().set_state(saved_state)
    resumed = world > 1 and (epoch or batch)
    offset = 1_000_003 * (epoch * 100_000 + batch + 1) if resumed else 0
    return torch.Generator().manual_seed(seed + 1000 * rank + offset)


def check_same_data(old, new, path):
    """A resume trains on the data the run began with: ``ValueError`` naming each data flag
    whose value differs (both values), unless ``old`` or ``new`` is unknown (``None``). A field
    that ``old`` does not record (a run begun before minireg recorded it) is not compared."""
    if not old or not new:
        return
    changed = [f"{flag} {old[part][key]!r}, now {new.get(part, {}).get(key)!r}"
               for (part, key), flag in DATA_FLAGS.items()
               if key in old.get(part, {}) and old[part][key] != new.get(part, {}).get(key)]
    if changed:
        raise ValueError(f"{path}: this run was trained on other data ({'; '.join(changed)}); "
                         "resume with the same data flags or start a new run (--out)")


def log_resumed_config(log, config, defaults, path, epoch, batch):
    """Keep ``log["config"]`` the config that ran last, and list in ``log["resumes"]`` what each
    resume changed (``{field: [old, new]}``). A field missing from an older log counts as its
    value in ``defaults`` (a default ``TrainConfig``). Raises ``ValueError`` naming ``path`` and
    the fields if a change is not in :data:`RESUMABLE_FIELDS`."""
    old, new, defaults = log["config"], asdict(config), asdict(defaults)
    changed = {k: [old.get(k, defaults.get(k)), v] for k, v in new.items()
               if old.get(k, defaults.get(k)) != v}
    fixed = sorted(k for k in changed if k not in RESUMABLE_FIELDS)
    if fixed:
        said = ", ".join(f"{k}: {changed[k][0]!r}, now {changed[k][1]!r}" for k in fixed)
        raise ValueError(f"{path}: this run was trained with other {', '.join(fixed)} ({said}); "
                         "resume with the same settings or start a new run (--out)")
    if changed:
        log.setdefault("resumes", []).append({"epoch": epoch, "batch": batch, "changed": changed})
        log["config"] = new


def check_world(state, world, path):
    """A state saved inside an epoch resumes only with the number of processes that saved it
    (the batches it skips were their shards); ``ValueError`` otherwise."""
    saved_world = state["log"].get("world_size", 1)
    if state.get("batch", 0) and saved_world != world:
        raise ValueError(f"{path} was saved inside epoch {state['epoch'] + 1} by {saved_world} "
                         f"process(es); resume it with {saved_world} (this run has {world}), or "
                         "from an epoch's end")
