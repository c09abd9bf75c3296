"""Rules shared by the unit tests (``tests/``) and the notebooks (nbval, ``notebooks/``).

The BOP object models of TUD-L and LM are data that a new user may not have: they are found or
fetched by :func:`minireg.data.models.bop_models_dir` (``MINIREG_BOP_MODELS``, ``data_dir()``,
else a download from the BOP release). A test that needs them asks for the ``bop_models``
fixture; a notebook whose recorded outputs depend on them is listed in
:data:`NOTEBOOKS_NEEDING_BOP_MODELS` (run on other data, its outputs would differ, so it is
skipped as a whole rather than compared). Both get the ``bop_models`` marker, so
``pytest -m bop_models`` runs exactly them, and without the models both are skipped with
:data:`SKIP_REASON` and why the lookup failed.
"""

import functools

import pytest

NOTEBOOKS_NEEDING_BOP_MODELS = {"09_tudl_evaluation.ipynb"}
SKIP_REASON = ("needs the BOP object models of TUD-L and LM: set MINIREG_BOP_MODELS to a folder "
               "with tudl/models and lm/models, or go online once (they are fetched into "
               "$MINIREG_DATA_DIR, 32 MB)")


@functools.cache
def _bop_models():
    """``({"tudl": Path, "lm": Path}, None)``, or ``(None, why not)`` when either is missing."""
    from minireg.data.models import bop_models_dir

    try:
        return {ds: bop_models_dir(ds) for ds in ("tudl", "lm")}, None
    except FileNotFoundError as e:
        return None, str(e)


def _needs_bop_models(item):
    return "bop_models" in getattr(item, "fixturenames", ()) \
        or item.path.name in NOTEBOOKS_NEEDING_BOP_MODELS


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects by marker
def pytest_collection_modifyitems(config, items):
    needing = [item for item in items if _needs_bop_models(item)]
    for item in needing:
        item.add_marker(pytest.mark.bop_models)
    if needing and (why := _bop_models()[1]):
        skip = pytest.mark.skip(reason=f"{SKIP_REASON} ({why})")
        for item in needing:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def bop_models():
    """``{"tudl": Path, "lm": Path}``: the two ``models/`` folders (LM-O uses LM's)."""
    models, why = _bop_models()
    if models is None:
        pytest.skip(f"{SKIP_REASON} ({why})")
    return models
