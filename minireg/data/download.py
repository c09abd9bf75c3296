"""Download and unpack the BOP datasets the paper uses (TUD-L, LM, LM-O), with stdlib ``urllib``.

Per dataset, the archives of its training and test pipeline (:data:`PLANS`): the base archive
(``camera.json``, targets), models, BOP'19 test images and the training images (TUD-L
``train_real``, LM ``train_pbr``; LM-O is evaluated with LM's models and trained on LM's
``train_pbr``, so its plan fetches those into ``root/lm``). :func:`download_bop_models` fetches
only the object models.

Each archive is fetched by :func:`~minireg.data.fetch.download_file` (resumable, verified,
atomic: see :mod:`.fetch`, where :class:`~minireg.data.fetch.DownloadError` lives too). An
archive is unpacked only after its rename, and marked done so a rerun skips it; a corrupt one is
deleted for the rerun.
"""

import shutil
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path

from .fetch import DownloadError, download_file
from .paths import data_dir

__all__ = ["DEFAULT_BASE_URL", "FLAT_TEMPLATE", "HF_TEMPLATE", "PLANS", "Archive", "download_bop",
           "download_bop_models", "unpack"]

DEFAULT_BASE_URL = "https://huggingface.co/datasets/bop-benchmark/datasets/resolve/main"
HF_TEMPLATE = "{base}/{ds}/{ds}_{part}.zip"  # Hugging Face mirror layout
FLAT_TEMPLATE = "{base}/{ds}_{part}.zip"  # older BOP host (bop.felk.cvut.cz/media/data/bop_datasets)
PLANS = {
    "tudl": (("tudl", "base"), ("tudl", "models"), ("tudl", "test_bop19"), ("tudl", "train_real")),
    "lm": (("lm", "base"), ("lm", "models"), ("lm", "test_bop19"), ("lm", "train_pbr")),
    "lmo": (("lmo", "base"), ("lmo", "test_bop19"), ("lm", "base"), ("lm", "models"),
            ("lm", "train_pbr")),
}


@dataclass(frozen=True)
class Archive:
    ds: str
    part: str

    @property
    def name(self):
        return f"{self.ds}_{self.part}.zip"

    def url(self, base_url=DEFAULT_BASE_URL, template=HF_TEMPLATE):
        return template.format(base=base_url.rstrip("/"), ds=self.ds, part=self.part)


def unpack(archive_path, ds_root):
    """Extract a BOP zip into ``ds_root`` (or its parent if the zip holds a top ``ds/`` folder).

    A corrupt or truncated archive is deleted (so a rerun downloads it again) and raises
    :class:`DownloadError` naming it; one with unsafe member paths is refused and kept.
    """
    archive_path, ds_root = Path(archive_path), Path(ds_root)
    try:
        with zipfile.ZipFile(archive_path) as zf:
            names = zf.namelist()
            if any(n.startswith("/") or ".." in Path(n).parts for n in names):
                raise DownloadError(f"refusing to unpack {archive_path}: unsafe member paths")
            tops = {n.split("/", 1)[0] for n in names}
            target = ds_root.parent if tops == {ds_root.name} else ds_root
            target.mkdir(parents=True, exist_ok=True)
            zf.extractall(target)
    except (zipfile.BadZipFile, zlib.error, EOFError) as e:
        archive_path.unlink(missing_ok=True)
        raise DownloadError(f"corrupt or truncated archive {archive_path} ({e}); deleted it, "
                            f"rerun to download it again") from None
    (ds_root / f".{archive_path.name}.unpacked").touch()


def download_bop(dataset, root=None, *, base_url=DEFAULT_BASE_URL, url_template=HF_TEMPLATE,
                 parts=None, checksums=None, keep_archives=False, progress=True, retries=3,
                 retry_wait=1.0):
    """Fetch and unpack one dataset's plan into ``root/{ds}`` (default ``root = data_dir()``).

    Args:
        dataset: ``"tudl"``, ``"lm"`` or ``"lmo"``.
        parts: optional subset of archive parts (e.g. ``("base", "models")``); a part that is not
            in the dataset's plan raises ``ValueError``.
        checksums: optional ``{archive name: sha256}``.
    Returns:
        ``Path`` of ``root/dataset``.
    """
    if dataset not in PLANS:
        raise ValueError(f"unknown dataset {dataset!r}; choose one of {sorted(PLANS)}")
    known = sorted({part for _, part in PLANS[dataset]})
    if unknown := sorted(set(parts or ()) - set(known)):
        raise ValueError(f"unknown part(s) {unknown} for {dataset!r}; choose from {known}")
    root = Path(root).expanduser().resolve() if root else data_dir()
    for ds, part in PLANS[dataset]:
        if parts is not None and part not in parts:
            continue
        arc, ds_root = Archive(ds, part), root / ds
        if (ds_root / f".{arc.name}.unpacked").exists():
            continue
        path = download_file(arc.url(base_url, url_template), root / "archives" / arc.name,
                             sha256=(checksums or {}).get(arc.name), retries=retries,
                             retry_wait=retry_wait, progress=progress)
        unpack(path, ds_root)
        if not keep_archives:
            path.unlink()
    if not keep_archives and (root / "archives").is_dir() and not any((root / "archives").iterdir()):
        shutil.rmtree(root / "archives")
    return root / dataset


def download_bop_models(dataset, root=None, **options):
    """Fetch and unpack only the object models of ``dataset`` (its plan's ``{ds}_models.zip``).

    Gives ``models/obj_XXXXXX.ply`` (mm) and ``models/models_info.json``; for ``"lmo"`` these are
    LM's models, in ``root/lm/models`` (where the BOP readers look when ``root/lmo`` has none).

    Args:
        dataset: ``"tudl"``, ``"lm"`` or ``"lmo"``.
        root: parent folder of the datasets (default ``data_dir()``).
        **options: keyword options of :func:`download_bop` other than ``parts``.
    Returns:
        ``Path`` of the models folder. Raises :class:`DownloadError` naming the archive if it
        gave no ``models_info.json`` or no ``obj_*.ply``.
    """
    root = download_bop(dataset, root, parts=("models",), **options).parent
    (ds,) = [d for d, part in PLANS[dataset] if part == "models"]
    models = root / ds / "models"
    missing = [w for w, ok in (("models_info.json", (models / "models_info.json").is_file()),
                               ("obj_*.ply", any(models.glob("obj_*.ply")))) if not ok]
    if missing:
        arc = Archive(ds, "models").name
        raise DownloadError(f"{arc} gave no {' and no '.join(missing)} in {models} (delete "
                            f"{root / ds / f'.{arc}.unpacked'} to unpack it again)")
    return models
