"""Checkpoints and run states: the one module that writes, reads, checks and names them.

Two kinds of ``.pt`` file, both written by ``torch.save`` and both holding only tensors and plain
data (names, numbers, lists, dicts), both with ``format_version`` (:data:`FORMAT_VERSION`):

- a **checkpoint** (:func:`save_checkpoint`): ``net``, ``net_config``, ``diffusion``,
  ``state_dict``, with a JSON card beside it (:func:`checkpoint_card`); the shipped ones are
  named by their path under :data:`CHECKPOINT_DIR` without ``.pt`` (``"tudl/diff-dcp"``);
- a **run state** (:func:`save_run_state`: ``last.pt`` and the kept ``epochNNN.pt`` of
  :func:`~minireg.train.train`): weights, optimiser, epoch, batch, noise generator state and the
  training log. :func:`load_checkpoint` reads one as the checkpoint of its weights, and
  :func:`export_run_state` turns one into a checkpoint with its card.

Layers: below training (:mod:`minireg.train`) and inference (:mod:`minireg.inference`), which
both import from here; above the networks and the diffusion config, which it builds.

Every read goes through :func:`read_pt`, with ``weights_only=True``: a file that would run code
when unpickled (a hostile ``last.pt``, say) is refused, never executed. Every write goes through
:func:`save_pt` or :func:`~minireg.atomic.copy_atomic`: a temporary file in the same folder, renamed over the
destination only once complete, so a kill or a full disk leaves the old file (or none), never a
truncated one.
"""

import json
import os
import pickle
import platform
from dataclasses import asdict
from pathlib import Path

import torch

from .atomic import write_atomically, write_text_atomic
from .diffusion import DiffusionConfig
from .geometry import check_count
from .inference_config import InferenceConfig
from .nets import build_surrogate

#: The shipped checkpoints: ``NAME.pt`` and its card ``NAME.json``, by dataset in sub-folders.
CHECKPOINT_DIR = Path(__file__).parent / "checkpoints"
#: Written into every checkpoint and run state; a file with a later version is refused (written
#: by a newer minireg). Files without the key were written before it and are version 1.
FORMAT_VERSION = 1
#: What :func:`save_checkpoint` writes into the ``.pt`` file (besides ``format_version``).
CHECKPOINT_KEYS = ("net", "net_config", "diffusion", "state_dict")


def read_pt(path, device="cpu"):
    """The object in the ``.pt`` file ``path``, loaded with ``weights_only=True``.

    Raises:
        ValueError: naming ``path`` and what is wrong: empty or truncated, not a file of tensors
            and plain data (random bytes, text, or pickled objects such as code), unreadable.
    """
    try:
        return torch.load(path, map_location=device, weights_only=True)
    except EOFError:
        raise ValueError(f"{path} cannot be read: the file is empty or truncated") from None
    except pickle.UnpicklingError:  # torch's message suggests weights_only=False: never here
        raise ValueError(f"{path} cannot be read: not a torch.save file of tensors and plain data "
                         "(random bytes, text such as JSON, or pickled objects, which could run "
                         "code: refused)") from None
    except (OSError, RuntimeError, ValueError) as e:  # e.g. a truncated zip, a folder
        raise ValueError(f"{path} cannot be read (corrupt or truncated?): "
                         f"{type(e).__name__}: {str(e).partition(chr(10))[0]}") from None


def save_pt(obj, path):
    """``torch.save(obj)`` to ``path`` atomically (:func:`~minireg.atomic.write_atomically`).
    Returns ``path``."""
    return write_atomically(path, lambda tmp: torch.save(obj, tmp))


# ---- checkpoints --------------------------------------------------------------------------------

def checkpoint_path(name_or_path):
    """The ``.pt`` path of a shipped checkpoint's name (``"tudl/diff-dcp"``: a path without a
    suffix, under :data:`CHECKPOINT_DIR`), or ``name_or_path`` itself if it has a suffix."""
    path = Path(name_or_path)
    return CHECKPOINT_DIR / f"{name_or_path}.pt" if not path.suffix else path


def save_checkpoint(path, net, model_name, diffusion, card):
    """Write ``path`` (``.pt``: weights + config) and ``path.with_suffix('.json')`` (the card).

    Raises ``ValueError`` (before writing anything) if ``diffusion.inference_steps`` is not an
    integer >= 1: a checkpoint that could only fail when used is not written.
    """
    check_count(diffusion.inference_steps, "inference_steps")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_pt({"format_version": FORMAT_VERSION, "net": model_name, "net_config": net.config(),
             "diffusion": asdict(diffusion),
             "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()}}, path)
    write_text_atomic(path.with_suffix(".json"), json.dumps(card, indent=1, sort_keys=False) + "\n")


def read_checkpoint(path, device="cpu"):
    """The dict of :data:`CHECKPOINT_KEYS` in ``path``; ``ValueError`` naming the file otherwise.

    A training run state (``last.pt`` or a kept ``epochNNN.pt`` of :func:`~minireg.train.train`)
    is read as the checkpoint of its weights (:func:`_from_run_state`).
    """
    try:
        state = read_pt(path, device)  # weights_only: a file that would run code is refused
    except ValueError as e:
        raise ValueError(f"checkpoint {e}") from None
    _check_version(state, path)
    if is_run_state(state):
        state = _from_run_state(state, path)
    problem = _checkpoint_problem(state)
    if problem:
        raise ValueError(f"{path} is not a minireg checkpoint: {problem}")
    return state


def _check_version(state, path):
    """``ValueError`` unless ``state`` (any loaded object) was written by this minireg's format
    or an earlier one (no ``format_version``: version 1)."""
    version = state.get("format_version", 1) if isinstance(state, dict) else 1
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise ValueError(f"{path} has format_version {version!r}: written by a newer minireg than "
                         f"this one (which reads up to {FORMAT_VERSION}); upgrade minireg")


def _missing_run_state_keys(state):
    """The :data:`RUN_STATE_KEYS` that ``state`` lacks (all of them for a non-dict)."""
    keys = state if isinstance(state, dict) else {}
    return [k for k in RUN_STATE_KEYS if k not in keys]


def is_run_state(state):
    """Whether a loaded ``.pt`` dict is a training run state (weights, optimiser and log)."""
    return isinstance(state, dict) and {"state_dict", "optimizer", "log"} <= set(state)


def _from_run_state(state, path):
    """A run state as the keys :func:`save_checkpoint` writes, plus ``"run_state"``: its
    ``file``, ``epoch`` and ``batch`` (complete epochs, then batches of the next) and ``log``."""
    if missing := _missing_run_state_keys(state):
        raise ValueError(f"{path} is a training run state missing {missing}: it cannot be read "
                         "as a checkpoint")
    log = state["log"]
    config = log.get("config") if isinstance(log, dict) else None
    if not isinstance(config, dict) or "diffusion" not in config:
        raise ValueError(f"{path} is a training run state whose log has no 'config' with a "
                         "'diffusion' entry: it cannot be read as a checkpoint")
    return {"net": state.get("net", net_name(config)), "net_config": state["net_config"],
            "diffusion": config["diffusion"], "state_dict": state["state_dict"],
            "run_state": {"file": Path(path).name, "epoch": state["epoch"],
                          "batch": state.get("batch", 0), "log": log}}


def _checkpoint_problem(state):
    """Why ``state`` is not what :func:`save_checkpoint` writes, or ``""`` if it is."""
    if not isinstance(state, dict):
        return f"it holds a {type(state).__name__}, not a dict with the keys {list(CHECKPOINT_KEYS)}"
    if state and all(isinstance(v, torch.Tensor) for v in state.values()):
        return (f"it is a bare state_dict (a dict of tensors); save_checkpoint also stores "
                f"{list(CHECKPOINT_KEYS[:3])}")
    missing = [key for key in CHECKPOINT_KEYS if key not in state]
    if missing:
        return f"missing key(s) {missing} (it has {sorted(map(str, state))})"
    kinds = {"net": str, "net_config": dict, "diffusion": dict, "state_dict": dict}
    wrong = [f"'{key}' must be a {kind.__name__}, got {type(state[key]).__name__}"
             for key, kind in kinds.items() if not isinstance(state[key], kind)]
    return "; ".join(wrong)


def _diffusion_config(stored, path):
    """The stored ``DiffusionConfig``, with its ``inference_steps`` checked."""
    try:
        diffusion = DiffusionConfig(**stored)
    except (TypeError, ValueError) as e:
        raise ValueError(f"checkpoint {path}: 'diffusion' does not fit DiffusionConfig: {e}") \
            from None
    try:
        check_count(diffusion.inference_steps, "inference_steps")
    except ValueError as e:
        raise ValueError(f"checkpoint {path}: {e}") from None
    return diffusion


def read_card(card_path):
    """The card next to a checkpoint as a dict (``{}`` if there is none)."""
    if not card_path.exists():
        return {}
    try:
        card = json.loads(card_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"checkpoint card {card_path} cannot be read as JSON: {e}") from None
    kind = "" if isinstance(card, dict) else type(card).__name__
    if kind:
        raise ValueError(f"checkpoint card {card_path} must hold a JSON object, got {kind}")
    return card


def load_checkpoint(name_or_path, expect=None, device="cpu"):
    """Load a checkpoint by shipped name (``"diff-dcp"``) or path; returns ``(net, diffusion, card)``.

    The path may also be a training run state (``last.pt``, or an ``epochNNN.pt`` kept by
    ``--keep-epochs``): its weights and diffusion config are loaded, and ``card`` is
    ``{"run_state": {"file", "epoch", "batch", "log"}}`` (``minireg export`` turns a run state
    into a checkpoint with a full card).

    Args:
        expect: optional dict of network constructor arguments the caller relies on; a mismatch
            with the stored config raises ``ValueError`` listing the differing keys.
    Raises:
        FileNotFoundError: no such file (the message lists the shipped checkpoints).
        ValueError: naming the file, if it cannot be read, is not a minireg checkpoint (see
            :func:`save_checkpoint`), does not fit its stored network, or its card is not JSON.
    """
    path = checkpoint_path(name_or_path)
    if not path.exists():
        known = sorted(p.stem for p in CHECKPOINT_DIR.glob("*.pt"))
        raise FileNotFoundError(f"no checkpoint at {path}; shipped checkpoints: {known}")
    state = read_checkpoint(path, device)
    cfg = state["net_config"]
    if expect:
        diff = {k: (cfg.get(k), v) for k, v in expect.items() if cfg.get(k) != v}
        if diff:
            raise ValueError(f"checkpoint {path.name} was trained with a different config "
                             f"(key: stored vs expected): {diff}")
    try:
        net = build_surrogate(state["net"], **cfg)
    except (TypeError, ValueError) as e:
        raise ValueError(f"checkpoint {path}: cannot build {state['net']!r}({cfg}): {e}") from None
    try:
        net.load_state_dict(state["state_dict"])
    except RuntimeError as e:
        raise ValueError(f"checkpoint {path.name} does not fit {state['net']}({cfg}): {e}") from None
    diffusion = _diffusion_config(state["diffusion"], path)
    card = {"run_state": state["run_state"]} if "run_state" in state else \
        read_card(path.with_suffix(".json"))
    return net.to(device).eval(), diffusion, card


# ---- run states ---------------------------------------------------------------------------------

def save_run_state(out_dir, net, opt, epoch, batch, log, noise_rng=None):
    """``last.pt``: after ``epoch`` complete epochs and ``batch`` batches of the next one, with
    the diffusion noise generator's state (a resumed run draws what the uninterrupted one would;
    each epoch's order is drawn from ``(seed, epoch)``, so ``batch`` batches can be skipped).
    ``log`` counts every one of those batches (a periodic save adds an entry for its part of the
    epoch), and ``log.json`` beside it is the same log."""
    out_dir.mkdir(parents=True, exist_ok=True)
    save_pt({"format_version": FORMAT_VERSION, "state_dict": net.state_dict(),
             "optimizer": opt.state_dict(), "epoch": epoch, "batch": batch,
             "noise_rng": noise_rng, "log": log, "net": net_name(log["config"]),
             "net_config": net.config()}, out_dir / "last.pt")
    write_text_atomic(out_dir / "log.json", json.dumps(log, indent=1))


#: What :func:`save_run_state` writes (besides ``format_version``, ``noise_rng``, ...).
RUN_STATE_KEYS = ("state_dict", "optimizer", "epoch", "log", "net_config")


def read_run_state(path, device="cpu"):
    """The run state dict in ``path`` (:func:`read_pt`); ``ValueError`` naming the file if it is
    not one (a checkpoint, another object, keys missing) or was written by a newer minireg."""
    state = read_pt(path, device)
    if missing := _missing_run_state_keys(state):
        raise ValueError(f"{path} is not a complete training run state ({type(state).__name__}): "
                         f"missing {missing}")
    _check_version(state, path)
    return state


def check_kept_epochs(out_dir, state):
    """Before a resume: every kept ``epochNNN.pt`` in ``out_dir`` loads. A copy cut short by a
    kill or a full disk before copies were atomic cannot be made again (``last.pt``, ``state``
    here, has moved on), so the resume is refused with the file named, to be deleted by hand."""
    for path in sorted(Path(out_dir).glob("epoch[0-9][0-9][0-9].pt")):
        try:
            read_pt(path)
        except ValueError as e:
            raise ValueError(f"{e}; this kept epoch of the run in {out_dir} is damaged and cannot "
                             f"be restored (last.pt is at epoch {state.get('epoch')}): delete it, then "
                             f"resume") from None


def net_name(config_dict):
    """The surrogate's name in a stored ``TrainConfig`` dict."""
    return config_dict["surrogate"]


# ---- cards and export ---------------------------------------------------------------------------

def epochs_completed(log):
    """The complete epochs of a training log (an epoch cut by ``--max-minutes`` or split by a
    resume is not complete)."""
    return sum(e.get("complete", True) for e in log["epochs"])


def checkpoint_card(name, net, log, data, points, machine, command):
    """The JSON card of a trained checkpoint (test metrics are added by
    :func:`~minireg.experiments.update_cards`).

    Args:
        name: the checkpoint's name (its file stem).
        net: the trained network.
        log: what :func:`~minireg.train.train` returned beside the network (its ``config`` is
            the run's ``TrainConfig`` as a dict).
        data: ``{"dataset", "split", "pairs"}`` it was trained on.
        points: ``{"n_source", "n_model"}`` per training pair (``None``: all).
        machine: where it was trained, in words.
        command: the command line that trained it.
    """
    config = log["config"]
    return {
        "name": name, "model": net_name(config), "mode": config["mode"],
        "parameters": sum(p.numel() for p in net.parameters()),
        "net_config": net.config(), "train_config": config, "data": data,
        "points": points,  # an epoch cut by --max-minutes (or split by a resume) is not complete
        "epochs_completed": epochs_completed(log),
        "pairs_seen": sum(e["pairs"] for e in log["epochs"]),
        "final_loss": log["epochs"][-1]["loss"] if log["epochs"] else None,  # None: cut in epoch 1
        "wall_minutes": round(log["wall_s"] / 60, 2),
        "machine": machine, "command": command,
    }


def export_checkpoint(path, net, log, data, points, command, extra=None):
    """Save a shipped-style checkpoint at ``path`` (a :class:`~pathlib.Path` ending ``.pt``) with
    its :func:`checkpoint_card` (updated with ``extra``) next to it; returns the card.

    The card's ``inference`` holds the settings it trained with
    (:meth:`~minireg.inference_config.InferenceConfig.from_training`) unless ``extra`` has one."""
    machine = (f"{platform.machine()}, {os.cpu_count()} cores, {log['threads']} torch threads, "
               f"{log.get('device', 'cpu')}, torch {log['torch']}")
    card = checkpoint_card(path.stem, net, log, data, points, machine, command)
    config = log["config"]
    diffusion = DiffusionConfig(**config["diffusion"])
    card["inference"] = InferenceConfig.from_training(card, diffusion).to_card()
    card.update(extra or {})
    save_checkpoint(path, net, net_name(config), diffusion, card)
    return card


def export_run_state(run_state, path, provenance=None, net_options=None, inference=None):
    """Save a training run state (``last.pt``, or an ``epochNNN.pt`` kept by ``--keep-epochs``) as
    a shipped-style checkpoint at ``path`` (``.pt``) with its card; returns the card.

    The card is the one ``minireg train --export`` writes at the end of a run, as if the run had
    ended at that state, plus ``exported_from`` (the file, its complete epochs and the batches of
    the next). Its ``data``, ``points`` and ``command`` are the run's ``provenance``, which
    ``minireg train`` records in the log; pass them for a run trained without it.
    ``net_options``: weightless options set in the exported network
    (:meth:`~minireg.nets.base.Surrogate.with_options`, e.g. ``{"num_iter_reverse": 5}`` chosen
    on val); the card lists them as ``net_options``. ``inference``: fields of the card's
    :class:`~minireg.inference_config.InferenceConfig` chosen on val, e.g. ``{"schedule":
    "linear"}``, over the settings it trained with.

    Raises:
        ValueError: naming the file, if it is not a run state, if neither the run's log nor
            ``provenance`` says what it was trained on, if an option is not weightless, or if
            an ``inference`` value is bad.
        TypeError: an ``inference`` key that is not a field of InferenceConfig.
    """
    net, diffusion, card = load_checkpoint(run_state)
    if "run_state" not in card:
        raise ValueError(f"{run_state} is a checkpoint, not a training run state (the last.pt or "
                         "epochNNN.pt of a minireg train --out folder)")
    state = card["run_state"]
    log = state["log"]
    provenance = provenance or log.get("provenance")
    if not provenance:
        raise ValueError(f"{run_state}: the run's log does not record its data and command (a run "
                         "begun before minireg recorded them); pass provenance={'data': ..., "
                         "'points': ..., 'command': ...} to minireg.checkpoint.export_run_state")
    trained = {"mode": log["config"]["mode"], "points": provenance.get("points")}
    settings = InferenceConfig.from_training(trained, diffusion).replace(**(inference or {}))
    if net_options:  # an option that is not weightless raises here, before anything is written
        net = net.with_options(**net_options)
    note = f"{sorted(inference)} set at export (minireg export), chosen on val" if inference else None
    extra = {"inference": settings.to_card(note),
             "exported_from": {"file": str(run_state), "epoch": state["epoch"],
                               "batch": state["batch"]}}
    if net_options:
        extra["net_options"] = dict(net_options)
    return export_checkpoint(Path(path), net, log, **provenance, extra=extra)
