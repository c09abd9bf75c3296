"""The two pose conventions minireg uses, and the conversion between them.

* ``H0`` (``T_model_from_source``): maps the *centred* source cloud onto the model, ``H0 . x ~ m``.
  This is what the networks predict and what the diffusion acts on (the paper's convention).
* ``cam_T_m2c`` (``T_cam_from_model``): BOP's pose, maps model points into the camera frame.

A source cloud is stored centred: ``source = p_cam - source_centroid`` with ``source_centroid``
``(3,)`` in camera coordinates (metres). Then ``p_cam = R m + t`` gives
``H0 = [[R^T, R^T (c - t)], [0, 1]]``, and back.
"""

import torch

from .lie import se3_from_rt, se3_inverse


def _offset(c, dtype, device):
    """The pure translation ``[[I, c], [0, 1]]``, ``(..., 4, 4)``."""
    c = torch.as_tensor(c, dtype=dtype, device=device)
    return se3_from_rt(torch.eye(3, dtype=dtype, device=device).expand(*c.shape[:-1], 3, 3), c)


def cam_T_m2c_to_H0(cam_T_m2c, source_centroid):
    """BOP pose ``(..., 4, 4)`` and source centroid ``(..., 3)`` -> ``H0 = T_model_from_source``."""
    T_cam_from_source = _offset(source_centroid, cam_T_m2c.dtype, cam_T_m2c.device)
    return se3_inverse(cam_T_m2c) @ T_cam_from_source


def H0_to_cam_T_m2c(H0, source_centroid):
    """Inverse of :func:`cam_T_m2c_to_H0`: ``T_model_from_source`` -> BOP ``cam_T_m2c``."""
    T_cam_from_source = _offset(source_centroid, H0.dtype, H0.device)
    return T_cam_from_source @ se3_inverse(H0)
