"""Find and load the object models of a BOP dataset (TUD-L, LM; LM-O uses LM's models).

The models folder is BOP's ``models/`` (``obj_{id:06d}.ply`` in mm, ``models_info.json``), as the
``{ds}_models.zip`` archive unpacks it. :func:`bop_models_dir` resolves it from, in this order:

1. an explicit ``models_dir`` argument;
2. the environment variable ``MINIREG_BOP_MODELS``;
3. ``data_dir()/{ds}/models`` (where ``download_bop.py --dataset {ds} --models-only`` and a full
   download put them), then ``data_dir()/bop/{ds}/models``;
4. if none holds them: fetched from the BOP release into ``data_dir()/{ds}/models``, once
   (:func:`fetch_bop_models`: TUD-L's 6.5 MB, LM's 26 MB unpacked), and every file checked against
   the SHA-256 sums in ``bop_models.sha256`` beside this module.

An argument or ``MINIREG_BOP_MODELS`` may name a parent of the datasets (``{tudl,lm}/models/``
inside), one BOP dataset root (with ``models/``) or a ``models/`` folder itself; a folder counts
only if it holds ``models_info.json``. Either one is used as given: nothing is fetched for it.
``MINIREG_BOP_URL`` replaces the base URL of the BOP mirror the fetch reads from.
"""

import hashlib
import os
import sys
from pathlib import Path

from . import bop_format
from .download import DEFAULT_BASE_URL, download_bop_models
from .fetch import DownloadError
from .paths import data_dir
from .render import SynthObject

ENV_VAR = "MINIREG_BOP_MODELS"
FETCH_MB = {"tudl": 6.5, "lm": 26.0}  # unpacked size of each models folder (MB, 10^6 bytes)
URL_ENV_VAR = "MINIREG_BOP_URL"
CHECKSUMS = Path(__file__).with_name("bop_models.sha256")  # sha256sum lines: DIGEST  ds/models/NAME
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
        ValueError: unknown dataset. FileNotFoundError: no folder found (and, without an
            argument or ``MINIREG_BOP_MODELS``, none could be fetched); the message names the
            dataset, every path tried, why the fetch failed and the download command.
    """
    if dataset not in MODELS_OF:
        raise ValueError(f"unknown BOP dataset {dataset!r}; choose one of {sorted(MODELS_OF)}")
    ds = MODELS_OF[dataset]
    may_fetch = False  # a folder given by argument or variable is used as given
    if models_dir is not None:
        tried, origin = _candidates(models_dir, ds), "models_dir argument"
    elif os.environ.get(ENV_VAR):
        tried, origin = _candidates(os.environ[ENV_VAR], ds), f"${ENV_VAR}"
    else:
        tried = [data_dir() / ds / "models", data_dir() / "bop" / ds / "models"]
        origin, may_fetch = f"data_dir() (${ENV_VAR} not set)", True
    for path in tried:
        if (path / "models_info.json").is_file():
            return path
    fetched = None
    if may_fetch:
        try:
            return fetch_bop_models(ds)
        except DownloadError as e:
            fetched = f"; fetching them failed: {str(e).rstrip('.')}"
    raise FileNotFoundError(
        f"no BOP models for {dataset!r} (models of {ds!r}) from the {origin}; tried (each needs "
        f"models_info.json): {', '.join(str(p) for p in tried)}{fetched or ''}. Get them with "
        f"`python data_scripts/download_bop.py --dataset {ds} --models-only` "
        f"(-> data_dir()/{ds}/models), or set {ENV_VAR} to a folder with {ds}/models/")


_failed_fetches = {}  # (ds, url, data_dir) -> the DownloadError: one try per process


def fetch_bop_models(ds, progress=True):
    """Download BOP's ``{ds}_models.zip`` into ``data_dir()/{ds}/models`` and check its files.

    The base URL is ``$MINIREG_BOP_URL`` or :data:`.download.DEFAULT_BASE_URL`. A failed fetch is
    not tried again in the same process (a test session or notebook looks the models up often).

    Args:
        ds: ``"tudl"`` or ``"lm"`` (the dataset that owns the models, :data:`MODELS_OF`).
    Returns:
        ``Path`` of the models folder.
    Raises:
        DownloadError: offline, the mirror refused, or a file differs from ``bop_models.sha256``
            (the message names the file; the bad files are deleted, so a rerun fetches again).
    """
    url = os.environ.get(URL_ENV_VAR) or DEFAULT_BASE_URL
    key = (ds, url, str(data_dir()))
    if key in _failed_fetches:
        raise _failed_fetches[key]
    print(f"minireg: fetching the BOP object models of {ds!r} (about {FETCH_MB[ds]} MB "
          f"unpacked) from {url} into {data_dir() / ds / 'models'}, once: renders of the "
          f"benchmark's objects need them (set {ENV_VAR} to use a local copy)", file=sys.stderr)
    try:
        models = download_bop_models(ds, base_url=url, progress=progress, retries=1)
        _verify(models, ds)
    except DownloadError as e:
        _failed_fetches[key] = e
        raise
    return models


def _checksums(ds):
    """``{file name: sha256}`` of ``ds``'s models, from :data:`CHECKSUMS`."""
    sums = {}
    for line in CHECKSUMS.read_text().splitlines():
        digest, path = line.split(maxsplit=1)
        if path.startswith(f"{ds}/models/"):
            sums[path.rsplit("/", 1)[1]] = digest
    return sums


def _verify(models, ds):
    """Every file named in :data:`CHECKSUMS` for ``ds`` is in ``models`` with its digest (files the
    list does not name, such as LM's ``obj_000003.ply``, are not checked)."""
    bad = []
    for name, digest in _checksums(ds).items():
        path = models / name
        if not path.is_file():
            bad.append(f"{name} missing")
        elif hashlib.sha256(path.read_bytes()).hexdigest() != digest:
            bad.append(f"{name} has another SHA-256")
            path.unlink()
    if bad:
        (models.parent / f".{ds}_models.zip.unpacked").unlink(missing_ok=True)
        raise DownloadError(f"the fetched models in {models} are not BOP's: {'; '.join(bad)} "
                            f"(checked against {CHECKSUMS}); rerun to fetch them again")


def _ply_ids(models_dir):
    ids = []
    for p in sorted(Path(models_dir).glob("obj_*.ply")):
        try:
            ids.append(int(p.stem[4:]))
        except ValueError:
            raise bop_format.BopFormatError(f"model file name {p} is not obj_XXXXXX.ply") from None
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
    bop_format.read_models_info(models_dir)  # validates every row (diameter, extents)
    info = {int(k): v for k, v in bop_format.read_json(info_path).items()}
    ids = _ply_ids(models_dir) if obj_ids is None else [int(i) for i in obj_ids]
    if not ids:
        raise bop_format.BopMissingFile(f"no obj_*.ply model files in {models_dir}")
    objects = []
    for obj_id in ids:
        if obj_id not in info:
            raise bop_format.BopFormatError(f"{info_path}: no entry for object {obj_id}")
        path = models_dir / f"obj_{obj_id:06d}.ply"
        mesh = bop_format.load_model_mesh(path)
        mesh.apply_scale(bop_format.MM)
        row = info[obj_id]
        objects.append(SynthObject(
            f"obj_{obj_id:06d}", mesh,
            tuple(tuple(float(x) for x in s) for s in row.get("symmetries_discrete", ())),
            tuple(dict(s) for s in row.get("symmetries_continuous", ())),
            obj_id=obj_id, source=path))
    return objects
