"""The grid search that chose the classical baselines' defaults (:class:`~minireg.baselines.BaselineConfig`).

It sits above :mod:`minireg.baselines` and :mod:`minireg.evaluate` because it scores each setting
with the evaluation harness; the search itself (:data:`~minireg.baselines.TUNING_STAGES`) is data
beside the defaults it produced.
"""

import itertools
from dataclasses import replace

import numpy as np
from tqdm.auto import tqdm

from .evaluate import evaluate


def _score(result):
    """Mean over methods of the mean of the four Table 1 fractions (5/10 deg, 1/2 cm)."""
    keys = ("re_5deg", "re_10deg", "te_1cm", "te_2cm")
    return float(np.mean([np.mean([s[k] for k in keys]) for s in result.summaries().values()]))


def tune_baselines(samples_val, stages=None, base=None, progress=False):
    """Grid-search the voxel / radius / gate parameters on a validation split.

    Each stage is ``(grid, methods)``: every combination of ``grid`` (``{field: values}`` over
    :class:`~minireg.baselines.BaselineConfig` fields) is scored by running ``methods`` (names
    from :func:`~minireg.baselines.classical_methods`) on ``samples_val``; the score is the mean,
    over the methods and the four Table 1 thresholds (5 and 10 deg, 1 and 2 cm, Euclidean TE of
    H0), of the fraction of samples below threshold. The best setting (ties: the earlier one)
    seeds the next stage.

    Args:
        samples_val: sequence of sample dicts (``source``, ``model``, ``H0``,
            ``source_centroid``, ...), a validation split (never the test split).
        stages: the search; ``None``: :data:`~minireg.baselines.TUNING_STAGES` (what chose the
            defaults).
        base: starting config (default ``BaselineConfig()``).
        progress: a progress bar over each stage's grid.
    Returns:
        ``(best_config, log)``; ``log`` lists ``{"stage", "settings", "score"}`` in search order.
    """
    from .baselines import TUNING_STAGES, BaselineConfig, classical_methods  # Open3D, lazily

    classical_methods()  # raises the ImportError that says how to install Open3D
    best = base or BaselineConfig()
    log = []
    for stage, (grid, methods) in enumerate(TUNING_STAGES if stages is None else stages):
        keys, top = list(grid), (-1.0, best)
        combos = list(itertools.product(*grid.values()))
        for values in tqdm(combos, desc=f"stage {stage}", leave=False, disable=not progress):
            settings = dict(zip(keys, values, strict=True))
            cfg = replace(best, **settings)
            chosen = {k: v for k, v in classical_methods(cfg).items() if k in methods}
            score = _score(evaluate(chosen, samples_val, progress=False, warmup=0))
            log.append({"stage": stage, "settings": settings, "score": score})
            if score > top[0]:
                top = (score, cfg)
        best = top[1]
    return best, log
