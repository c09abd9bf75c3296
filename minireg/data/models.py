"""Find and load the object models of a BOP dataset (TUD-L, LM; LM-O uses LM's models).

The models folder is BOP's ``models/`` (``obj_{id:06d}.ply`` in mm, ``models_info.json``), as the
``{ds}_models.zip`` archive unpacks it. :func:`bop_models_dir` resolves it from, in this order:

1. an explicit ``models_dir`` argument;
2. the environment variable ``MINIREG_BOP_MODELS``;
3. ``data_dir()/{ds}/models`` (where ``download_bop.py --dataset {ds} --models-only`` and a full
   download put them), then ``data_dir()/bop/{ds}/models``.

An argument or ``MINIREG_BOP_MODELS`` may name a parent of the datasets (``{tudl,lm}/models/``
inside), one BOP dataset root (with ``models/``) or a ``models/`` folder itself; a folder counts
only if it holds ``models_info.json``.
"""

import os
from pathlib import Path

from . import bop
from .paths import data_dir
from .synthetic import SynthObject

ENV_VAR = "MINIREG_BOP_MODELS"
MODELS_OF = {"tudl": "tudl", "lm": "lm", "lmo": "lm"}  # LM-O is evaluated with LM's models


def _candidates(base, ds):
    base = Path(base).expanduser().resolve()
    return [base / ds / "models", base / "models", base]


def bop_models_dir(dataset, models_dir=None):
    """The ``models/`` folder of ``dataset`` (see the module docstring for the search order).

    Args:
        dataset: ``"tudl"``, ``"lm"`` or ``"lmo"`` (``"lmo"`` -> LM's models).
        models_dir: optional explicit folder; if given, only it is searched.
    Returns:
        ``Path`` of a folder holding ``models_info.json``.
    Raises:
        ValueError: unknown dataset. FileNotFoundError: no folder found; the message names the
            dataset, every path tried and the download command.
    """
    if dataset not in MODELS_OF:
        raise ValueError(f"unknown BOP dataset {dataset!r}; choose one of {sorted(MODELS_OF)}")
    ds = MODELS_OF[dataset]
    if models_dir is not None:
        tried, origin = _candidates(models_dir, ds), "models_dir argument"
    elif os.environ.get(ENV_VAR):
        tried, origin = _candidates(os.environ[ENV_VAR], ds), f"${ENV_VAR}"
    else:
        tried = [data_dir() / ds / "models", data_dir() / "bop" / ds / "models"]
        origin = f"data_dir() (${ENV_VAR} not set)"
    for path in tried:
        if (path / "models_info.json").is_file():
            return path
    raise FileNotFoundError(
        f"no BOP models for {dataset!r} (models of {ds!r}) from the {origin}; tried (each needs "
        f"models_info.json): {', '.join(str(p) for p in tried)}. Get them with "
        f"`python data_scripts/download_bop.py --dataset {ds} --models-only` "
        f"(-> data_dir()/{ds}/models), or set {ENV_VAR} to a folder with {ds}/models/")


def _ply_ids(models_dir):
    ids = []
    for p in sorted(Path(models_dir).glob("obj_*.ply")):
        try:
            ids.append(int(p.stem[4:]))
        except ValueError:
            raise bop.BopFormatError(f"model file name {p} is not obj_XXXXXX.ply") from None
    return ids


def load_bop_objects(models_dir, obj_ids=None):
    """Load BOP models as :class:`SynthObject` in metres, in the BOP model frame (not re-centred:
    rendered poses are then exactly BOP poses of these models).

    Args:
        models_dir: a BOP ``models/`` folder.
        obj_ids: object ids to load; ``None`` = every ``obj_*.ply`` in the folder.
    Returns:
        list of :class:`SynthObject` named ``obj_000005``, with ``obj_id``, ``source`` (the PLY)
        and the ``symmetries_discrete`` / ``symmetries_continuous`` of ``models_info.json``.
    Raises:
        BopFormatError (or its BopMissingFile): naming ``models_info.json`` (missing, corrupt, or
            without a requested id) or the PLY file (missing, unreadable, no triangles).
    """
    models_dir = Path(models_dir).expanduser().resolve()
    info_path = models_dir / "models_info.json"
    bop.read_models_info(models_dir)  # validates every row (diameter, extents)
    info = {int(k): v for k, v in bop.read_json(info_path).items()}
    ids = _ply_ids(models_dir) if obj_ids is None else [int(i) for i in obj_ids]
    if not ids:
        raise bop.BopMissingFile(f"no obj_*.ply model files in {models_dir}")
    objects = []
    for obj_id in ids:
        if obj_id not in info:
            raise bop.BopFormatError(f"{info_path}: no entry for object {obj_id}")
        path = models_dir / f"obj_{obj_id:06d}.ply"
        mesh = bop.load_model_mesh(path)
        mesh.apply_scale(bop.MM)
        row = info[obj_id]
        objects.append(SynthObject(
            f"obj_{obj_id:06d}", mesh,
            tuple(tuple(float(x) for x in s) for s in row.get("symmetries_discrete", ())),
            tuple(dict(s) for s in row.get("symmetries_continuous", ())),
            obj_id=obj_id, source=path))
    return objects
