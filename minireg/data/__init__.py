"""Data: BOP datasets (real and synthetic) turned into registration pairs ``(source, model, H0)``.

* :mod:`.paths` -- ``data_dir()`` (env ``MINIREG_DATA_DIR``, default ``~/.cache/minireg``).
* :mod:`.bop` -- read/write the BOP file layout (mm at the boundary, metres inside).
* :mod:`.pairs` -- ``build_pairs(root, split, targets, ...)`` -> ``PairSet`` (samples + report).
* :mod:`.dataset` -- ``PairDataset``, a torch ``Dataset`` with pose-consistent augmentation.
* :mod:`.synthetic` -- ray-cast BOP datasets; the ``minireg-synth`` benchmark.
* :mod:`.models` -- find (``bop_models_dir``) and load a BOP dataset's object models.
* :mod:`.bop_synth` -- renders of the real TUD-L / LM models with real BOP pose statistics.
* :mod:`.download` -- fetch TUD-L / LM / LM-O from the official BOP hosting.
"""

from .bop_synth import ensure_bop_synth, load_bop_synth
from .dataset import Augment, PairDataset
from .models import bop_models_dir, load_bop_objects
from .pairs import PairReport, PairSet, build_pairs
from .paths import data_dir
from .synthetic import ensure_minireg_synth, load_minireg_synth

__all__ = ["Augment", "PairDataset", "PairReport", "PairSet", "bop_models_dir", "build_pairs",
           "data_dir", "ensure_bop_synth", "ensure_minireg_synth", "load_bop_objects",
           "load_bop_synth", "load_minireg_synth"]
