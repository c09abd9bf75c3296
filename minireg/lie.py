"""Batched, differentiable maps on SO(3) and SE(3).

One file on purpose, though over ~300 lines: the course reads it as one piece, the SO(3) maps
then the SE(3) maps built on them, each a closed form with no hand-written Jacobian. Checking that
a matrix is a rotation or a transform lives in :mod:`minireg.lie_checks`, drawing random ones in
:mod:`minireg.lie_sampling`.

Conventions (stated once, tested in ``tests/test_lie.py``):

* A twist ``xi`` in se(3) is a ``(..., 6)`` tensor ``(rho, phi)``: **translation first**, then
  rotation, as in Sola et al., "A micro Lie theory" (2018), pypose and Sophus.
  ``phi`` is an axis-angle vector in radians, ``rho`` is in the units of the translation (metres in
  minireg).
* Rotations are ``(..., 3, 3)`` matrices, transforms are ``(..., 4, 4)`` homogeneous matrices
  ``[[R, t], [0, 1]]`` acting on column vectors: ``y = R x + t``.
* Any leading batch shape; float32 and float64; dtype and device follow the input. float16 and
  bfloat16 inputs are computed in float32 and cast back (small-angle thresholds underflow there).

Every map has a closed form with small-angle (and, for Log, near-pi) branches chosen so that values
*and gradients* are finite everywhere: ``theta = 0`` exactly, ``theta = pi`` exactly and everything
in between. ``so3_log`` goes through a unit quaternion picked by Shepperd's method, which stays
accurate near pi where the ``arccos`` of the trace used by many codes loses half its digits
(written once, :func:`_quat_rows`, for both logarithms and :func:`rotmat_to_quat`).
No Python loops and no batched 3x3 matmuls in the hot paths: each entry is written out. The hot
paths also keep Python numbers out of tensor arithmetic: each one is converted to the tensor's dtype
on every op (extra dispatches, which weigh most at batch 1, the reverse process). Constants are
cached 0-dim tensors (:func:`_c`) and series go through :func:`_poly`. Measured timings:
``tests/benchmarks/results/bench_lie.json``.
"""


import numpy as np
import torch

# Below these angles the closed forms lose digits to cancellation; Taylor series take over.
_SMALL = 0.3  # radians, for the (theta - sin)/theta^3 and Log's V^-1 coefficients
_TINY = 1e-4  # radians, for sin(theta)/theta-type coefficients
# Half precision: _TINY**2 underflows to 0 in float16, so the maps with thresholds run in float32.
_HALF = (torch.float16, torch.bfloat16)


_CONSTANTS = {}


def _c(value, like):
    """``value`` as a cached 0-dim tensor of ``like``'s dtype and device.

    Made outside inference mode even when first asked for inside it: an inference tensor could
    not be saved for a later backward pass.
    """
    key = (value, like.dtype, like.device)
    const = _CONSTANTS.get(key)
    if const is None:
        with torch.inference_mode(False):
            const = _CONSTANTS[key] = torch.tensor(value, dtype=like.dtype, device=like.device)
    return const


def _poly(x, *coeffs):
    """``c0 + c1 x + c2 x^2 + ...`` by Horner's rule, one ``addcmul`` per degree."""
    out = _c(coeffs[-1], x)
    for c in reversed(coeffs[:-1]):
        out = torch.addcmul(_c(c, x), out, x)  # c + out * x
    return out


def check_trailing(x, name, shape, fn):
    """Raise unless ``x`` is a tensor whose trailing dimensions are ``shape``; the messages name
    the function ``fn`` and its argument ``name``."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{fn}: argument '{name}' must be a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[len(x.shape) - len(shape):]) != shape or x.dim() < len(shape):
        want = "(..., " + ", ".join(map(str, shape)) + ")"
        raise ValueError(f"{fn}: argument '{name}' must have shape {want}, got {tuple(x.shape)}")


def _soa(x, k):
    """``(..., k)`` -> ``k`` contiguous ``(M,)`` rows, one per entry (a single transposing copy).

    Entry-wise arithmetic on contiguous rows is faster on CPU than on strided views or on
    ``(..., 3, 3)`` tensors, and its backward stays cheap.
    """
    return x.reshape(-1, k).t().contiguous().unbind(0)


def _blend(mask, a, b):
    """``a`` where the float 0/1 ``mask`` is 1, else ``b``: ``torch.lerp``, whose kernel is exact
    at weights 0 and 1 (``start + w d`` below 1/2, ``end - (1 - w) d`` above) if both branches
    are finite, and much cheaper than ``torch.where`` on CPU. Callers keep both finite."""
    return torch.lerp(b, a, mask)


def _cross(ax, ay, az, bx, by, bz):
    """Entries of ``a x b``."""
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def so3_hat(phi):
    """Skew-symmetric matrix ``[phi]_x`` with ``[phi]_x v = phi x v``.

    Args:
        phi: ``(..., 3)``.
    Returns:
        ``(..., 3, 3)``.
    """
    check_trailing(phi, "phi", (3,), "so3_hat")
    x, y, z = phi.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(*phi.shape[:-1], 3, 3)


def so3_vee(Phi):
    """Inverse of :func:`so3_hat`; reads the antisymmetric part of ``(..., 3, 3)`` -> ``(..., 3)``."""
    check_trailing(Phi, "Phi", (3, 3), "so3_vee")
    return 0.5 * torch.stack(
        [Phi[..., 2, 1] - Phi[..., 1, 2], Phi[..., 0, 2] - Phi[..., 2, 0],
         Phi[..., 1, 0] - Phi[..., 0, 1]], dim=-1)


def _coefficients(theta2):
    """A = sin(t)/t, B = (1 - cos t)/t^2, C = (t - sin t)/t^3 as functions of t^2, Taylor near 0."""
    dt = theta2.dtype
    tiny = (theta2 < _c(_TINY**2, theta2)).to(dt)
    small = (theta2 < _c(_SMALL**2, theta2)).to(dt)
    theta = torch.sqrt(theta2 + tiny)  # + 1 in the series branch keeps the closed form finite
    half = theta * _c(0.5, theta)
    t2, s2 = theta2 * tiny, theta2 * small  # series arguments, zero (finite) where unused
    A = _blend(tiny, _poly(t2, 1, -1 / 6, 1 / 120), torch.sin(theta) / theta)
    sinc_half = _blend(tiny, _poly(t2, 1, -1 / 24, 1 / 1920), torch.sin(half) / half)
    B = sinc_half * sinc_half * _c(0.5, theta)  # 2 sin^2(t/2) / t^2: no cancellation
    C = _blend(small, _poly(s2, 1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800),
               (_c(1.0, A) - A) / (theta2 + small))  # (1 - A) / t^2 = (t - sin t) / t^3
    return A, B, C


def _exp_rows(x, y, z):
    """Entries of ``Exp(phi) = I + A K + B K^2`` (``K^2 = phi phi^T - theta^2 I``) and B, C."""
    theta2 = x * x + y * y + z * z
    A, B, C = _coefficients(theta2)
    Ax, Ay, Az = A * x, A * y, A * z
    Bx, By, Bz = B * x, B * y, B * z
    Bxx, Byy, Bzz, Bxy, Bxz, Byz = Bx * x, By * y, Bz * z, Bx * y, Bx * z, By * z
    one = _c(1.0, x)
    R = [one - (Byy + Bzz), Bxy - Az, Bxz + Ay,
         Bxy + Az, one - (Bxx + Bzz), Byz - Ax,
         Bxz - Ay, Byz + Ax, one - (Bxx + Byy)]
    return R, B, C


def so3_exp(phi):
    """Rodrigues: ``Exp(phi) = I + A K + B K^2`` with ``K = [phi]_x``.

    Args:
        phi: ``(..., 3)`` axis-angle in radians.
    Returns:
        ``(..., 3, 3)`` rotation matrices.
    """
    check_trailing(phi, "phi", (3,), "so3_exp")
    if phi.dtype in _HALF:
        return so3_exp(phi.float()).to(phi.dtype)
    R, _, _ = _exp_rows(*_soa(phi, 3))
    return torch.stack(R, -1).reshape(*phi.shape[:-1], 3, 3)


def rotmat_to_quat(R):
    """Unit quaternion ``(w, x, y, z)`` with ``w >= 0`` (Shepperd's method). ``(..., 3, 3) -> (..., 4)``.

    The quaternion of :func:`_quat_rows` (the logarithms' Shepperd pivot), normalised.
    """
    check_trailing(R, "R", (3, 3), "rotmat_to_quat")
    if R.dtype in _HALF:
        return rotmat_to_quat(R.float()).to(R.dtype)
    q = torch.stack(_quat_rows(*_soa(R, 9)), -1).reshape(*R.shape[:-2], 4)
    return q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)


def _quat_rows(m00, m01, m02, m10, m11, m12, m20, m21, m22):
    """Entries ``(w, x, y, z)`` of an unnormalised quaternion of ``R`` with ``w >= 0``: Shepperd's
    method, the one copy (:func:`rotmat_to_quat` and the logarithms).

    The row of the largest pivot of the symmetric matrix below is ``4 q_i q`` with
    ``|q_i| >= 1/2``, so it is well conditioned. It is not normalised: the logarithms use only
    ``atan2`` and ratios of its entries, which do not depend on its scale.
    """
    dt, one, zero = m00.dtype, _c(1.0, m00), _c(0.0, m00)
    d0, d1, d2 = m21 - m12, m02 - m20, m10 - m01  # 4 w (x, y, z)
    s01, s02, s12 = m01 + m10, m02 + m20, m12 + m21  # 4 xy, 4 xz, 4 yz
    p0, p1 = m00 + m11 + m22 + one, m00 - m11 - m22 + one  # 4 w^2, 4 x^2
    p2, p3 = m11 - m00 - m22 + one, m22 - m00 - m11 + one  # 4 y^2, 4 z^2
    p23 = torch.maximum(p2, p3)
    fw = (p0 >= torch.maximum(p1, p23)).to(dt)  # one-hot choice of the largest pivot
    fx = (one - fw) * (p1 >= p23).to(dt)
    fy = (one - (fw + fx)) * (p2 >= p3).to(dt)
    fz = one - (fw + fx + fy)
    w = fw * p0 + fx * d0 + fy * d1 + fz * d2
    sign = torch.sub(one, (w < zero).to(dt), alpha=2)  # 1 - 2 [w < 0]: w >= 0 gives |phi| <= pi
    w = sign * w
    vx = sign * (fw * d0 + fx * p1 + fy * s01 + fz * s02)
    vy = sign * (fw * d1 + fx * s01 + fy * p2 + fz * s12)
    vz = sign * (fw * d2 + fx * s02 + fy * s12 + fz * p3)
    return w, vx, vy, vz


def _log_rows(*m):
    """Entries of ``phi = Log(R)`` plus ``factor = |phi| / |v|`` and ``w`` of the unnormalised
    quaternion ``(w, v)`` of ``R`` (:func:`_quat_rows`); ``m``: the nine entries of ``R``."""
    w, vx, vy, vz = _quat_rows(*m)
    dt, one = w.dtype, _c(1.0, w)
    # phi = 2 atan2(|v|, w) v / |v|; for |v| / |q| < 5e-5 the factor's series (2/w)(1 - s^2/(3w^2)).
    s2 = vx * vx + vy * vy + vz * vz
    tiny = (s2 < (s2 + w * w) * _c((_TINY / 2) ** 2, w)).to(dt)
    s = torch.sqrt(s2 + tiny)
    w_safe = w - tiny + one  # w > 0 in the series branch; w = 0 at pi elsewhere
    two = _c(2.0, w)
    series = torch.reciprocal(w_safe) * two * (one - s2 / (_c(3.0, w) * w_safe * w_safe))
    factor = _blend(tiny, series, two * torch.atan2(s, w) / s)
    return factor * vx, factor * vy, factor * vz, factor, w


def so3_log(R):
    """Inverse of :func:`so3_exp`; returns ``phi`` with ``|phi| <= pi``.

    Via a quaternion ``(w, v)`` of ``R`` (Shepperd's method, ``w >= 0``):
    ``phi = 2 atan2(|v|, w) v / |v|``; for ``|v| -> 0`` the factor ``2 atan2(s, w) / s`` uses its
    series ``(2 / w)(1 - s^2 / (3 w^2))``. At exactly pi the sign of the axis is arbitrary (both are
    valid logarithms).

    ``R`` must be a rotation; nothing here checks it (this is a hot path): other matrices give
    meaningless results without an error, e.g. the reflection ``diag(1, 1, -1)`` gives 0. Check
    inputs from users and files with :func:`minireg.lie_checks.is_rotation` or
    :func:`minireg.lie_checks.check_so3`.

    Args:
        R: ``(..., 3, 3)`` rotation matrices.
    Returns:
        ``(..., 3)`` axis-angle in radians.
    """
    check_trailing(R, "R", (3, 3), "so3_log")
    if R.dtype in _HALF:
        return so3_log(R.float()).to(R.dtype)
    x, y, z, _, _ = _log_rows(*_soa(R, 9))
    return torch.stack([x, y, z], -1).reshape(*R.shape[:-2], 3)


def _split(H):
    return H[..., :3, :3], H[..., :3, 3]


def se3_from_rt(R, t):
    """``[[R, t], [0, 1]]`` from rotations ``(..., 3, 3)`` and translations ``(..., 3)``.

    The one builder of homogeneous transforms in minireg. Torch tensors give a tensor (dtype and
    device of ``R``, differentiable); numpy arrays give a numpy array (their common dtype).
    """
    if isinstance(R, np.ndarray):
        H = np.zeros((*R.shape[:-2], 4, 4), dtype=np.result_type(R, t))
        H[..., :3, :3], H[..., :3, 3], H[..., 3, 3] = R, t, 1
        return H
    bottom = torch.zeros(*R.shape[:-2], 1, 4, dtype=R.dtype, device=R.device)
    bottom[..., 0, 3] = 1
    return torch.cat([torch.cat([R, t.unsqueeze(-1)], -1), bottom], -2)


def se3_exp(xi):
    """``Exp(rho, phi) = [[Exp(phi), V rho], [0, 1]]`` with ``V = I + B K + C K^2``.

    ``V rho = rho + B phi x rho + C phi x (phi x rho)``, written with cross products.

    Args:
        xi: ``(..., 6)`` twist, translation first ``(rho, phi)``.
    Returns:
        ``(..., 4, 4)`` transforms.
    """
    check_trailing(xi, "xi", (6,), "se3_exp")
    if xi.dtype in _HALF:
        return se3_exp(xi.float()).to(xi.dtype)
    rx, ry, rz, x, y, z = _soa(xi, 6)
    R, B, C = _exp_rows(x, y, z)
    c1 = _cross(x, y, z, rx, ry, rz)  # phi x rho
    c2 = _cross(x, y, z, *c1)  # phi x (phi x rho)
    tx, ty, tz = (r + B * a + C * b for r, a, b in zip((rx, ry, rz), c1, c2))
    o, one = torch.zeros_like(x), torch.ones_like(x)
    H = torch.stack([*R[0:3], tx, *R[3:6], ty, *R[6:9], tz, o, o, o, one], -1)
    return H.reshape(*xi.shape[:-1], 4, 4)


def se3_log(H):
    """Inverse of :func:`se3_exp`: ``rho = V^-1 t`` with ``V^-1 = I - K / 2 + D K^2``.

    ``D = (1 - (theta / 2) cot(theta / 2)) / theta^2``, with the series
    ``1/12 + theta^2/720 + theta^4/30240 + ...`` (five terms) below 0.3 rad; ``(theta / 2) cot(theta / 2)`` is read
    off the quaternion of ``R`` as ``(theta / 2) w / |v|`` (no trigonometry).

    Args:
        H: ``(..., 4, 4)`` transforms.
    Returns:
        ``(..., 6)`` twists ``(rho, phi)``.
    """
    check_trailing(H, "H", (4, 4), "se3_log")
    if H.dtype in _HALF:
        return se3_log(H.float()).to(H.dtype)
    m00, m01, m02, tx, m10, m11, m12, ty, m20, m21, m22, tz = _soa(H[..., :3, :], 12)
    x, y, z, factor, w = _log_rows(m00, m01, m02, m10, m11, m12, m20, m21, m22)
    theta2 = x * x + y * y + z * z
    small = (theta2 < _c(_SMALL**2, theta2)).to(theta2.dtype)
    t2 = theta2 * small  # series argument, zero where unused
    D = _blend(small, _poly(t2, 1 / 12, 1 / 720, 1 / 30240, 1 / 1209600, 1 / 47900160),  # theta/2 = factor |v|/2
               torch.sub(_c(1.0, w), factor * w, alpha=0.5) / (theta2 + small))
    c1 = _cross(x, y, z, tx, ty, tz)  # phi x t
    c2 = _cross(x, y, z, *c1)  # phi x (phi x t)
    rx, ry, rz = (torch.sub(t, a, alpha=0.5) + D * b for t, a, b in zip((tx, ty, tz), c1, c2))
    return torch.stack([rx, ry, rz, x, y, z], -1).reshape(*H.shape[:-2], 6)


def se3_inverse(H):
    """``H^-1 = [[R^T, -R^T t], [0, 1]]`` for ``(..., 4, 4)`` transforms."""
    check_trailing(H, "H", (4, 4), "se3_inverse")
    R, t = _split(H)
    Rt = R.transpose(-1, -2)
    return se3_from_rt(Rt, -(Rt * t.unsqueeze(-2)).sum(-1))


def transform_points(H, X):
    """Apply ``H`` to points: ``R x + t``.

    Args:
        H: ``(..., 4, 4)`` transforms.
        X: ``(..., N, 3)`` points; leading shapes broadcast with ``H``'s.
    Returns:
        ``(..., N, 3)``.
    """
    check_trailing(H, "H", (4, 4), "transform_points")
    check_trailing(X, "X", (3,), "transform_points")
    if X.dim() < 2:
        raise ValueError(f"transform_points: argument 'X' must have shape (..., N, 3), got {tuple(X.shape)}")
    R, t = _split(H)
    return X @ R.transpose(-1, -2) + t.unsqueeze(-2)


def se3_interpolate(H0, w):
    """The paper's interpolation ``F(w; H0, I) = Exp((1 - w) Log(I H0^-1)) H0`` (Eq. 6).

    Because ``Log(H0^-1) = -Log(H0)`` and ``Exp(a x) Exp(b x) = Exp((a + b) x)``, this equals
    ``Exp(w Log(H0))``, which is how it is computed (one Log, one Exp). ``w = 1`` gives ``H0``,
    ``w = 0`` the identity; the diffusion uses ``w = sqrt(alpha_bar_t)``.

    Args:
        H0: ``(..., 4, 4)``.
        w: float or tensor broadcastable to ``H0.shape[:-2]``.
    Returns:
        ``(..., 4, 4)``.
    """
    check_trailing(H0, "H0", (4, 4), "se3_interpolate")
    w = torch.as_tensor(w, dtype=H0.dtype, device=H0.device)
    return se3_exp(w[..., None] * se3_log(H0))


def quat_to_rotmat(q):
    """``(..., 4)`` quaternions ``(w, x, y, z)`` (normalised here) -> ``(..., 3, 3)``."""
    check_trailing(q, "q", (4,), "quat_to_rotmat")
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(*q.shape[:-1], 3, 3)


def se3_distance(Ha, Hb):
    """Geodesic-style error ``|Log(Ha^-1 Hb)|`` split into (translation, rotation) norms, ``(..., 2)``."""
    xi = se3_log(se3_inverse(Ha) @ Hb)
    return torch.stack([xi[..., :3].norm(dim=-1), xi[..., 3:].norm(dim=-1)], -1)
