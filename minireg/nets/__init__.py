"""Surrogate registration networks ``f_theta(X_t, M) -> H`` (paper Eq. 12): DCP and RPM-Net.

Both map a source ``(B, N, 3)`` and a model ``(B, M, 3)`` (metres) to ``(B, 4, 4)`` transforms
with ``transform_points(H, source) ~ model``, and implement the contract of :mod:`.base`
(``encode_model``, ``encode_source``, ``config``, ``reverse_kwargs``).

The networks are imported on first use (PEP 562), so that importing the contract
(``minireg.nets.base``, as the diffusion layer does) loads no network code.
"""

import importlib

#: name -> (module, class) of every surrogate; a new surrogate is one line here.
_SURROGATES = {"dcp": ("minireg.nets.dcp", "DCP"), "rpmnet": ("minireg.nets.rpmnet", "RPMNet")}
#: the names ``build_surrogate`` and ``minireg train --surrogate`` accept (no network imported)
SURROGATE_NAMES = tuple(_SURROGATES)


def _surrogate_class(key):
    module, cls = _SURROGATES[key]
    return getattr(importlib.import_module(module), cls)


def surrogate_class(name: str):
    """The class of the surrogate called ``name`` (case-insensitive), imported on first use."""
    key = str(name).lower()
    if key not in _SURROGATES:
        raise ValueError(f"unknown surrogate 'name'={name!r}; choose from {sorted(_SURROGATES)}")
    return _surrogate_class(key)


def build_surrogate(name: str, **kwargs):
    """Build a surrogate by name (``"dcp"`` or ``"rpmnet"``, case-insensitive) from plain kwargs.

    ``build_surrogate(name, **net.config())`` rebuilds a network's architecture, e.g. from a
    checkpoint.
    """
    return surrogate_class(name)(**kwargs)


def __getattr__(name):
    if name == "SURROGATES":
        return {key: _surrogate_class(key) for key in _SURROGATES}
    classes = {cls: key for key, (_, cls) in _SURROGATES.items()}
    if name in classes:
        return _surrogate_class(classes[name])
    raise AttributeError(f"module 'minireg.nets' has no attribute {name!r}")


__all__ = ["DCP", "SURROGATES", "SURROGATE_NAMES", "RPMNet", "build_surrogate", "surrogate_class"]
