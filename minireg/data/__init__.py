"""Data: BOP datasets (real and synthetic) turned into registration pairs ``(source, model, H0)``.

* :mod:`.paths` -- ``data_dir()`` (env ``MINIREG_DATA_DIR``, default ``~/.cache/minireg``).
* :mod:`.bop` -- read a BOP dataset's scenes and targets; :mod:`.bop_format` -- the file layer
  under it (JSON, poses, cameras, meshes, PNGs; mm at the boundary, metres inside).
* :mod:`.pairs` -- ``build_pairs(root, split, targets, ...)`` -> ``PairSet`` (samples + report);
  beside it :mod:`.pair_config` (``PairConfig``, ``PairReport``, ``PairSet``),
  :mod:`.pair_clouds` (depth + mask -> source cloud, model sampling) and :mod:`.pair_cache`.
* :mod:`.dataset` -- ``PairDataset``, a torch ``Dataset`` with pose-consistent augmentation.
* :mod:`.datasets` -- the dataset registry: one ``DatasetEntry`` per dataset.
* :mod:`.render` -- the ray-cast renderer; :mod:`.render_bop` -- its renders written as BOP
  datasets; :mod:`.synthetic` -- the ``minireg-synth`` benchmark.
* :mod:`.models` -- find (``bop_models_dir``) and load a BOP dataset's object models.
* :mod:`.bop_synth` -- renders of the real TUD-L / LM models with real BOP pose statistics.
* :mod:`.download` -- the download plans of TUD-L / LM / LM-O; :mod:`.fetch` -- one verified,
  resumable file download.
"""

from .bop_synth import ensure_bop_synth, load_bop_synth
from .dataset import Augment, PairDataset
from .models import bop_models_dir, load_bop_objects
from .pair_config import PairReport, PairSet
from .pairs import build_pairs
from .paths import data_dir
from .synthetic import ensure_minireg_synth, load_minireg_synth

__all__ = ["Augment", "PairDataset", "PairReport", "PairSet", "bop_models_dir", "build_pairs",
           "data_dir", "ensure_bop_synth", "ensure_minireg_synth", "load_bop_objects",
           "load_bop_synth", "load_minireg_synth"]
