"""The registration-method contract: what the evaluation harness calls.

A *registration method* takes a source cloud and a model cloud and returns the pose that carries
the source onto the model. The classical baselines (:class:`minireg.baselines.ClassicalMethod`),
the trained surrogates (:class:`minireg.inference.Registrar`) and any plain function with the same
signature are registration methods; :func:`minireg.evaluate.evaluate` runs them all the same way.

This module imports nothing from minireg (nor torch): it is the contract alone.
"""

from typing import Protocol, runtime_checkable


@runtime_checkable
class RegistrationMethod(Protocol):
    """``method(source, model) -> H``, the one interface of every registration method.

    Convention (the one statement of it; the methods' docstrings refer here):

    * ``source``: ``(N, 3)`` points in metres, the observed cloud (the data readers centre it on its
      centroid).
    * ``model``: ``(M, 3)`` points in metres, in the object's model frame.
    * returns ``H``: a ``(4, 4)`` rigid transform ``T_model_from_source``, metres, so that
      ``transform_points(H, source) ~ model``, on ``source``'s device.
    * stacks: ``source (B, N, 3)`` and ``model (B, M, 3)`` give ``(B, 4, 4)``. Every method takes
      single pairs; one whose ``batched`` attribute is true also takes stacks, and the harness
      then may time it per batch (throughput). Methods without ``batched`` run pair by pair.

    ``isinstance(obj, RegistrationMethod)`` checks only that ``obj`` is callable (a runtime check
    cannot see shapes); a method is named by the key it is given in ``evaluate``'s dict.
    """

    def __call__(self, source, model):
        """Register ``source`` ``(N, 3)`` / ``(B, N, 3)`` onto ``model`` ``(M, 3)`` / ``(B, M, 3)``
        (metres); returns ``T_model_from_source`` ``(4, 4)`` / ``(B, 4, 4)``."""
        ...  # pragma: no cover - the protocol has no body
