"""Tests for ``minireg.lie`` (and ``minireg.lie_checks``, ``minireg.lie_sampling``): oracles
(float64 ``matrix_exp``, naive loops, quaternion products), properties (round trips, group
identities) and the accuracy buckets of the foundation issue.

Twists are translation first, ``xi = (rho, phi)``. Accuracy is the max absolute entry error over
``N_PER_BUCKET`` samples per bucket of rotation angle; ``tests/benchmarks/bench_lie.py`` runs the
same buckets with 1e5 samples and against pypose and roma.
"""

import math

import numpy as np
import pytest
import torch

from minireg import lie
from minireg.lie_checks import check_se3, check_so3, is_rotation
from minireg.lie_sampling import random_se3, random_so3

N_PER_BUCKET = 10_000
TOL32 = 2e-6  # the float32 accuracy requirement (max abs error)
TOL64 = 1e-12
BUCKETS = ["zero", "1e-9..1e-6", "1e-6..0.1", "general", "haar", "pi-1e-4..pi", "pi"]
DTYPES = [torch.float32, torch.float64]
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


# ----------------------------------------------------------------------------- oracles / samplers

def random_axes(n, generator):
    """``(n, 3)`` float64 unit vectors, uniform on the sphere."""
    a = torch.randn(n, 3, generator=generator, dtype=torch.float64)
    return a / a.norm(dim=-1, keepdim=True)


def sample_phi(bucket, n, generator):
    """``(n, 3)`` float64 axis-angle vectors whose angle lies in ``bucket``."""
    def angles(lo, hi, log=False):
        u = torch.rand(n, 1, generator=generator, dtype=torch.float64)
        if log:
            return torch.exp(math.log(lo) + u * (math.log(hi) - math.log(lo)))
        return lo + u * (hi - lo)

    if bucket == "zero":
        return torch.zeros(n, 3, dtype=torch.float64)
    if bucket == "haar":  # angle of a uniform unit quaternion, computed independently of minireg
        q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
        q = torch.where(q[:, :1] < 0, -q, q)
        v = q[:, 1:]
        s = v.norm(dim=-1, keepdim=True)
        return 2 * torch.atan2(s, q[:, :1]) * v / s
    if bucket == "pi":
        return math.pi * random_axes(n, generator)
    lo, hi, log = {"1e-9..1e-6": (1e-9, 1e-6, True), "1e-6..0.1": (1e-6, 0.1, True),
                   "general": (0.1, math.pi - 0.1, False),
                   "pi-1e-4..pi": (math.pi - 1e-4, math.pi, False)}[bucket]
    return angles(lo, hi, log) * random_axes(n, generator)


def sample_xi(bucket, n, seed):
    """``(n, 6)`` float64 twists ``(rho, phi)``: normal ``rho`` (metres), bucketed angle."""
    g = torch.Generator().manual_seed(seed)
    phi = sample_phi(bucket, n, g)
    rho = torch.randn(n, 3, generator=g, dtype=torch.float64)
    return torch.cat([rho, phi], -1)


def fixed_angle_xi(theta, dtype, n=4):
    """``(n, 6)`` twists with rotation angle ``theta`` about random axes, in ``dtype``."""
    g = torch.Generator().manual_seed(8)
    phi = theta * random_axes(n, g)
    return torch.cat([torch.randn(n, 3, generator=g, dtype=torch.float64), phi], -1).to(dtype)


def naive_hat(phi):
    """``(..., 3) -> (..., 3, 3)`` by writing the skew matrix entry by entry."""
    M = torch.zeros(*phi.shape[:-1], 3, 3, dtype=phi.dtype)
    M[..., 0, 1], M[..., 0, 2], M[..., 1, 2] = -phi[..., 2], phi[..., 1], -phi[..., 0]
    M[..., 1, 0], M[..., 2, 0], M[..., 2, 1] = phi[..., 2], -phi[..., 1], phi[..., 0]
    return M


def twist_matrix(xi):
    """The 4x4 matrix ``[[hat(phi), rho], [0, 0]]`` of a twist ``(rho, phi)``."""
    M = torch.zeros(*xi.shape[:-1], 4, 4, dtype=xi.dtype)
    M[..., :3, :3] = naive_hat(xi[..., 3:])
    M[..., :3, 3] = xi[..., :3]
    return M


def exp_oracle(xi):
    """float64 ``matrix_exp`` of the twist matrix of exactly the given (possibly float32) values."""
    return torch.linalg.matrix_exp(twist_matrix(xi.double()))


def quat_mul(a, b):
    """Hamilton product of ``(..., 4)`` quaternions ``(w, x, y, z)``."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([aw * bw - ax * bx - ay * by - az * bz,
                        aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw], -1)


def quat_rotate_oracle(q):
    """Rotation matrix of unit ``q`` from ``q (0, e_j) q*``, column by column."""
    conj = q * q.new_tensor([1, -1, -1, -1])
    cols = [quat_mul(quat_mul(q, q.new_tensor(e).expand_as(q)), conj)[..., 1:]
            for e in ([0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1])]
    return torch.stack(cols, -1)


def max_err(a, b):
    return (a.double() - b.double()).abs().max().item()


# ----------------------------------------------------------------------------- accuracy buckets

@pytest.mark.parametrize("bucket", BUCKETS)
def test_se3_exp_matches_matrix_exp_float32(bucket):
    xi = sample_xi(bucket, N_PER_BUCKET, seed=1).float()
    assert max_err(lie.se3_exp(xi), exp_oracle(xi)) <= TOL32


@pytest.mark.parametrize("bucket", BUCKETS)
def test_se3_exp_matches_matrix_exp_float64(bucket):
    xi = sample_xi(bucket, 2000, seed=2)
    assert max_err(lie.se3_exp(xi), exp_oracle(xi)) <= TOL64


@pytest.mark.parametrize("bucket", BUCKETS)
def test_so3_exp_matches_matrix_exp_float32(bucket):
    phi = sample_xi(bucket, N_PER_BUCKET, seed=3)[:, 3:].float()
    ref = torch.linalg.matrix_exp(naive_hat(phi.double()))
    assert max_err(lie.so3_exp(phi), ref) <= TOL32


@pytest.mark.parametrize("bucket", BUCKETS)
def test_exp_of_log_is_identity_float32(bucket):
    X = exp_oracle(sample_xi(bucket, N_PER_BUCKET, seed=4)).float()  # float32 transforms
    assert max_err(lie.se3_exp(lie.se3_log(X)), X) <= TOL32
    R = X[:, :3, :3]
    assert max_err(lie.so3_exp(lie.so3_log(R)), R) <= TOL32


@pytest.mark.parametrize("bucket", BUCKETS)
def test_round_trips_float64(bucket):
    xi = sample_xi(bucket, 2000, seed=30)
    X = exp_oracle(xi)
    assert max_err(lie.se3_exp(lie.se3_log(X)), X) <= TOL64
    keep = xi[:, 3:].norm(dim=-1) <= math.pi - 1e-3
    if keep.any():
        assert max_err(lie.se3_log(lie.se3_exp(xi[keep])), xi[keep]) <= TOL64


@pytest.mark.parametrize("bucket", [b for b in BUCKETS if not b.startswith("pi")])
def test_log_of_exp_is_identity_float32(bucket):
    xi = sample_xi(bucket, N_PER_BUCKET, seed=5).float()
    xi = xi[xi[:, 3:].norm(dim=-1) <= math.pi - 1e-3]  # the Haar bucket reaches past the cut
    assert len(xi) > N_PER_BUCKET // 2
    assert max_err(lie.se3_log(lie.se3_exp(xi)), xi) <= TOL32
    assert max_err(lie.so3_log(lie.so3_exp(xi[:, 3:])), xi[:, 3:]) <= TOL32


@pytest.mark.parametrize("dtype,tol", [(torch.float32, TOL32), (torch.float64, TOL64)])
def test_log_at_exactly_pi_up_to_sign(dtype, tol):
    xi = sample_xi("pi", 2000, seed=6)
    X = exp_oracle(xi).to(dtype)
    out = lie.se3_log(X)
    assert out.dtype == dtype
    phi, phi_hat = xi[:, 3:], out[:, 3:].double()
    err = torch.minimum((phi_hat - phi).abs().amax(-1), (phi_hat + phi).abs().amax(-1))
    assert err.max().item() <= tol
    assert max_err(lie.so3_log(X[:, :3, :3]).abs(), phi.abs()) <= tol
    assert max_err(lie.se3_exp(out), X) <= tol  # the sign choice is consistent with rho


def test_so3_log_angle_never_exceeds_pi():
    R = random_so3(N_PER_BUCKET, torch.Generator().manual_seed(7), dtype=torch.float64)
    assert lie.so3_log(R).norm(dim=-1).max().item() <= math.pi + 1e-12


@pytest.mark.parametrize("theta", [10.0, 100.0, 1000.0])
def test_exp_of_large_angles(theta):
    """Angles past 2 pi (e.g. from an unbounded network output) still give rotations."""
    xi = fixed_angle_xi(theta, torch.float32, n=100)
    H = lie.se3_exp(xi)
    check_se3(H, "H", atol=1e-5)
    assert max_err(H, exp_oracle(xi)) <= 1e-6 * theta
    assert max_err(lie.se3_exp(lie.se3_log(H)), H) <= TOL32 * theta


def test_empty_batch():
    assert lie.se3_exp(torch.zeros(0, 6)).shape == (0, 4, 4)
    assert lie.se3_log(torch.zeros(0, 4, 4)).shape == (0, 6)
    assert lie.so3_log(torch.zeros(2, 0, 3, 3)).shape == (2, 0, 3)
    assert lie.so3_exp(torch.zeros(0, 3)).shape == (0, 3, 3)


# ----------------------------------------------------------------------------- gradients

def _weighted_sum_grad(fn, x):
    x = x.clone().requires_grad_()
    y = fn(x)
    weights = torch.linspace(-1, 1, y.numel(), dtype=y.dtype).reshape(y.shape)
    (g,) = torch.autograd.grad((weights * y).sum(), x)
    return g


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("theta", [0.0, 1e-8, 1e-4, math.pi - 1e-4, math.pi])
def test_gradients_finite(theta, dtype):
    xi = fixed_angle_xi(theta, dtype)
    H = lie.se3_exp(xi).detach()
    for fn, x in [(lie.se3_exp, xi), (lie.so3_exp, xi[:, 3:]), (lie.se3_log, H),
                  (lie.so3_log, H[:, :3, :3]), (lambda h: lie.se3_interpolate(h, 0.3), H)]:
        g = _weighted_sum_grad(fn, x)
        assert torch.isfinite(g).all(), (fn, theta, dtype)


@pytest.mark.parametrize("theta", [0.0, 1e-8, 1e-4, math.pi - 1e-4])
def test_float32_jacobians_match_float64(theta):
    """Finite is not enough: the float32 gradients must also be accurate at the branch points."""
    xi = fixed_angle_xi(theta, torch.float64)
    H = lie.se3_exp(xi)
    for fn, x in [(lie.se3_exp, xi), (lie.se3_log, H)]:
        g64 = _weighted_sum_grad(fn, x)
        g32 = _weighted_sum_grad(fn, x.float())
        assert max_err(g32, g64) <= 1e-4 * max(1.0, g64.abs().max().item()), (fn, theta)


# Angles at the series boundaries (1e-4, 0.3 rad) are avoided: finite differences straddling them
# see the truncation of the series, not a wrong gradient.
GRADCHECK_ANGLES = [0.0, 1e-6, 1e-3, 0.2, 0.5, 1.5, 3.0, math.pi - 1e-4]


@pytest.mark.parametrize("theta", GRADCHECK_ANGLES)
def test_gradcheck_exp(theta):
    xi = fixed_angle_xi(theta, torch.float64).requires_grad_()
    assert torch.autograd.gradcheck(lie.se3_exp, (xi,))
    phi = xi[:, 3:].detach().clone().requires_grad_()
    assert torch.autograd.gradcheck(lie.so3_exp, (phi,))


@pytest.mark.parametrize("theta", GRADCHECK_ANGLES)
def test_gradcheck_log(theta):
    """Log is differentiated as a function of all matrix entries (perturbations leave SO(3))."""
    H = lie.se3_exp(fixed_angle_xi(theta, torch.float64)).requires_grad_()
    assert torch.autograd.gradcheck(lie.se3_log, (H,))
    R = H[:, :3, :3].detach().clone().requires_grad_()
    assert torch.autograd.gradcheck(lie.so3_log, (R,))


def test_gradcheck_log_on_the_manifold():
    """Tangent-space derivative ``d Log(H Exp(delta)) / d delta`` at ``delta = 0``."""
    H = lie.se3_exp(sample_xi("general", 4, seed=9))
    delta = torch.zeros(4, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda d: lie.se3_log(H @ lie.se3_exp(d)), (delta,))


def test_exp_jacobian_at_zero_is_the_generators():
    J = torch.autograd.functional.jacobian(lie.se3_exp, torch.zeros(6, dtype=torch.float64))
    for i in range(6):
        e = torch.zeros(6, dtype=torch.float64)
        e[i] = 1
        torch.testing.assert_close(J[..., i], twist_matrix(e))


# ----------------------------------------------------------------------------- identities

@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-5), (torch.float64, 1e-12)])
def test_inverse(dtype, tol):
    H = random_se3(1000, trans_scale=2.0, generator=torch.Generator().manual_seed(10),
                   dtype=dtype)
    eye = torch.eye(4, dtype=dtype).expand_as(H)
    Hinv = lie.se3_inverse(H)
    assert max_err(H @ Hinv, eye) <= tol and max_err(Hinv @ H, eye) <= tol
    torch.testing.assert_close(Hinv, torch.linalg.inv(H), atol=tol, rtol=0)


@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-5), (torch.float64, 1e-12)])
def test_log_of_inverse_is_minus_log(dtype, tol):
    H = lie.se3_exp(sample_xi("general", 1000, seed=11)).to(dtype)
    assert max_err(lie.se3_log(lie.se3_inverse(H)), -lie.se3_log(H)) <= tol


@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-5), (torch.float64, 1e-12)])
def test_one_parameter_subgroup(dtype, tol):
    g = torch.Generator().manual_seed(12)
    xi = sample_xi("haar", 1000, seed=13).to(dtype)
    s, t = (3 * torch.rand(2, 1000, 1, generator=g, dtype=torch.float64) - 1.5).to(dtype)
    lhs = lie.se3_exp(s * xi) @ lie.se3_exp(t * xi)
    assert max_err(lhs, lie.se3_exp((s + t) * xi)) <= tol


def test_hat_vee():
    g = torch.Generator().manual_seed(14)
    phi = torch.randn(50, 3, generator=g, dtype=torch.float64)
    v = torch.randn(50, 3, generator=g, dtype=torch.float64)
    K = lie.so3_hat(phi)
    torch.testing.assert_close(K, naive_hat(phi), rtol=0, atol=0)
    torch.testing.assert_close(K.transpose(-1, -2), -K)
    torch.testing.assert_close((K @ v[..., None])[..., 0], torch.linalg.cross(phi, v))
    torch.testing.assert_close(lie.so3_vee(K), phi)
    M = torch.randn(50, 3, 3, generator=g, dtype=torch.float64)
    skew = 0.5 * (M - M.transpose(-1, -2))
    torch.testing.assert_close(lie.so3_hat(lie.so3_vee(skew)), skew)
    torch.testing.assert_close(lie.so3_vee(M), lie.so3_vee(skew))  # reads the antisymmetric part


@pytest.mark.parametrize("dtype", DTYPES)
def test_so3_exp_is_rotation_block_of_se3_exp(dtype):
    xi = sample_xi("haar", 1000, seed=15).to(dtype)
    H = lie.se3_exp(xi)
    torch.testing.assert_close(lie.so3_exp(xi[:, 3:]), H[:, :3, :3], rtol=0, atol=0)
    bottom = torch.tensor([0, 0, 0, 1], dtype=dtype).expand(1000, 4)
    assert torch.equal(H[:, 3, :], bottom)
    torch.testing.assert_close(lie.so3_log(H[:, :3, :3]), lie.se3_log(H)[:, 3:], rtol=0, atol=0)


@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-5), (torch.float64, 1e-12)])
def test_interpolate_is_the_papers_formula(dtype, tol):
    H0 = lie.se3_exp(sample_xi("general", 500, seed=16)).to(dtype)
    eye = torch.eye(4, dtype=dtype)
    for w in [0.0, 0.1, 0.5, 0.9, 1.0]:
        paper = lie.se3_exp((1 - w) * lie.se3_log(eye @ lie.se3_inverse(H0))) @ H0  # Eq. 6
        assert max_err(lie.se3_interpolate(H0, w), paper) <= tol, w
    assert torch.equal(lie.se3_interpolate(H0, 0.0), eye.expand_as(H0))
    assert max_err(lie.se3_interpolate(H0, 1.0), H0) <= (TOL32 if dtype == torch.float32 else tol)
    w = torch.rand(500, generator=torch.Generator().manual_seed(17), dtype=torch.float64)
    per_sample = lie.se3_interpolate(H0, w.to(dtype))
    for i in [0, 123, 499]:
        assert max_err(per_sample[i], lie.se3_interpolate(H0[i], w[i].item())) <= tol


def test_interpolate_stays_on_the_screw_path():
    """``F(w)`` lies on the screw path Exp(w Log H0): its Log is ``w`` times ``Log H0``."""
    H0 = lie.se3_exp(sample_xi("general", 200, seed=18))
    for w in [0.25, 0.75]:
        torch.testing.assert_close(lie.se3_log(lie.se3_interpolate(H0, w)), w * lie.se3_log(H0))


def test_random_so3_is_haar():
    n = 20_000
    R = random_so3(n, torch.Generator().manual_seed(19), dtype=torch.float64)
    assert R.shape == (n, 3, 3) and R.dtype == torch.float64
    check_so3(R, "R", atol=1e-12)
    assert R.mean(0).abs().max().item() < 5 * math.sqrt(1 / 3 / n)  # E[R] = 0 for Haar
    # The angle of a Haar rotation has CDF (theta - sin theta) / pi; Kolmogorov-Smirnov at 1%.
    theta = torch.arccos(((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1, 1)).sort()[0]
    cdf = (theta - torch.sin(theta)) / math.pi
    ecdf = torch.arange(1, n + 1, dtype=torch.float64) / n
    ks = torch.maximum((ecdf - cdf).abs(), (ecdf - 1 / n - cdf).abs()).max().item()
    assert ks < 1.63 / math.sqrt(n)


def test_random_so3_and_se3_seeded_and_typed():
    a = random_so3(10, torch.Generator().manual_seed(20))
    b = random_so3(10, torch.Generator().manual_seed(20))
    assert torch.equal(a, b) and a.dtype == torch.float32
    check_so3(a, "a")
    H = random_se3(20_000, trans_scale=0.3, generator=torch.Generator().manual_seed(21),
                   dtype=torch.float64)
    assert H.shape == (20_000, 4, 4) and H.dtype == torch.float64
    check_se3(H, "H", atol=1e-12)
    assert abs(H[:, :3, 3].std().item() - 0.3) < 0.01
    assert torch.equal(random_se3(3, generator=torch.Generator().manual_seed(1)),
                       random_se3(3, generator=torch.Generator().manual_seed(1)))


@pytest.mark.parametrize("dtype,tol", [(torch.float32, 1e-6), (torch.float64, 1e-13)])
def test_quaternion_round_trips(dtype, tol):
    g = torch.Generator().manual_seed(22)
    q = torch.randn(5000, 4, generator=g, dtype=torch.float64)
    q = (q / q.norm(dim=-1, keepdim=True)).to(dtype)
    R = lie.quat_to_rotmat(q)
    assert max_err(R, quat_rotate_oracle(q.double())) <= tol
    q_back = lie.rotmat_to_quat(R)
    assert (q_back[:, 0] >= 0).all()
    assert max_err(q_back.norm(dim=-1), torch.ones(5000)) <= tol
    canon = torch.where(q[:, :1] < 0, -q, q)
    assert max_err(q_back, canon) <= 10 * tol  # R -> q costs a few ulps more
    assert max_err(lie.quat_to_rotmat(q_back), R) <= 10 * tol
    torch.testing.assert_close(lie.quat_to_rotmat(3.0 * q), R)  # normalised internally


@pytest.mark.parametrize("dtype", DTYPES)
def test_transform_points_against_loop(dtype):
    g = torch.Generator().manual_seed(23)
    H = random_se3(3, generator=g, dtype=dtype)
    X = torch.randn(3, 7, 3, generator=g, dtype=torch.float64).to(dtype)
    Y = lie.transform_points(H, X)
    assert Y.shape == (3, 7, 3) and Y.dtype == dtype
    for b in range(3):
        for i in range(7):
            y = [sum(H[b, r, c].item() * X[b, i, c].item() for c in range(3)) + H[b, r, 3].item()
                 for r in range(3)]
            tol = 1e-5 if dtype == torch.float32 else 1e-12
            assert max_err(Y[b, i], torch.tensor(y, dtype=torch.float64)) <= tol
    # One transform for a batch of clouds, and homogeneous coordinates as a second oracle.
    Y1 = lie.transform_points(H[0], X)
    Xh = torch.cat([X, torch.ones(3, 7, 1, dtype=dtype)], -1)
    torch.testing.assert_close(Y1, (Xh @ H[0].T)[..., :3])


def test_se3_distance():
    H = lie.se3_exp(sample_xi("general", 100, seed=24))
    delta = sample_xi("general", 100, seed=25) * 0.5
    d = lie.se3_distance(H, H @ lie.se3_exp(delta))
    torch.testing.assert_close(d, torch.stack([delta[:, :3].norm(dim=-1),
                                               delta[:, 3:].norm(dim=-1)], -1))
    assert lie.se3_distance(H, H).abs().max().item() < 1e-7


# ----------------------------------------------------------------------- shapes, dtypes, devices

BATCH = (2, 3, 4)


def _calls(dtype, device):
    """(name, fn, args, expected output shape) for every public map at batch shape ``BATCH``."""
    g = torch.Generator().manual_seed(26)
    xi = torch.randn(*BATCH, 6, generator=g, dtype=torch.float64).to(dtype=dtype, device=device)
    H = lie.se3_exp(xi)
    R = H[..., :3, :3]
    q = torch.randn(*BATCH, 4, generator=g, dtype=torch.float64).to(dtype=dtype, device=device)
    X = torch.randn(*BATCH, 5, 3, generator=g, dtype=torch.float64).to(dtype=dtype, device=device)
    w = torch.rand(BATCH, generator=g, dtype=torch.float64).to(dtype=dtype, device=device)
    return [
        ("so3_hat", lie.so3_hat, (xi[..., 3:],), (*BATCH, 3, 3)),
        ("so3_vee", lie.so3_vee, (R,), (*BATCH, 3)),
        ("so3_exp", lie.so3_exp, (xi[..., 3:],), (*BATCH, 3, 3)),
        ("so3_log", lie.so3_log, (R,), (*BATCH, 3)),
        ("se3_exp", lie.se3_exp, (xi,), (*BATCH, 4, 4)),
        ("se3_log", lie.se3_log, (H,), (*BATCH, 6)),
        ("se3_inverse", lie.se3_inverse, (H,), (*BATCH, 4, 4)),
        ("transform_points", lie.transform_points, (H, X), (*BATCH, 5, 3)),
        ("se3_interpolate", lie.se3_interpolate, (H, w), (*BATCH, 4, 4)),
        ("quat_to_rotmat", lie.quat_to_rotmat, (q,), (*BATCH, 3, 3)),
        ("rotmat_to_quat", lie.rotmat_to_quat, (R,), (*BATCH, 4)),
        ("se3_distance", lie.se3_distance, (H, H), (*BATCH, 2)),
    ]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", DTYPES)
def test_batch_shape_dtype_device(dtype, device):
    for name, fn, args, shape in _calls(dtype, device):
        out = fn(*args)
        assert out.shape == shape, name
        assert out.dtype == dtype and out.device.type == device, name
        # Batched evaluation equals element-by-element evaluation.
        index = (1, 2, 3)
        single = fn(*[a[index] for a in args])
        torch.testing.assert_close(out[index], single, msg=name)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("dtype", DTYPES)
def test_samplers_dtype_device(dtype, device):
    R = random_so3(4, dtype=dtype, device=device)
    H = random_se3(4, dtype=dtype, device=device)
    assert R.shape == (4, 3, 3) and H.shape == (4, 4, 4)
    for t in (R, H):
        assert t.dtype == dtype and t.device.type == device


def test_unbatched_inputs():
    xi = sample_xi("general", 1, seed=27)[0]
    H = lie.se3_exp(xi)
    assert H.shape == (4, 4) and lie.se3_log(H).shape == (6,)
    torch.testing.assert_close(lie.se3_log(H), xi)
    assert lie.so3_exp(xi[3:]).shape == (3, 3) and lie.so3_log(H[:3, :3]).shape == (3,)


# ----------------------------------------------------------------------------- bad input

BAD_SHAPES = [
    (lie.so3_hat, "phi", (5, 4)), (lie.so3_vee, "Phi", (5, 3, 4)), (lie.so3_exp, "phi", (5, 6)),
    (lie.so3_log, "R", (5, 4, 4)), (lie.se3_exp, "xi", (5, 3)), (lie.se3_exp, "xi", (6, 1)),
    (lie.se3_log, "H", (5, 3, 4)), (lie.se3_inverse, "H", (3, 3)),
    (lie.se3_interpolate, "H0", (4,)), (lie.quat_to_rotmat, "q", (5, 3)),
]


@pytest.mark.parametrize("fn,name,shape", BAD_SHAPES, ids=lambda v: getattr(v, "__name__", str(v)))
def test_wrong_trailing_shape_names_argument_and_shape(fn, name, shape):
    with pytest.raises(ValueError) as err:
        fn(torch.zeros(shape), *([0.5] if fn is lie.se3_interpolate else []))
    msg = str(err.value)
    assert f"'{name}'" in msg and str(shape) in msg and fn.__name__ in msg


def test_transform_points_bad_shapes():
    H = torch.eye(4)
    with pytest.raises(ValueError, match=r"'X'.*\(5, 4\)"):
        lie.transform_points(H, torch.zeros(5, 4))
    with pytest.raises(ValueError, match=r"'X'.*\(3,\)"):
        lie.transform_points(H, torch.zeros(3))
    with pytest.raises(ValueError, match=r"'H'.*\(3, 4\)"):
        lie.transform_points(torch.zeros(3, 4), torch.zeros(5, 3))


def test_non_tensor_input_raises_type_error():
    with pytest.raises(TypeError, match="'xi'"):
        lie.se3_exp([0.0] * 6)


def test_check_se3_and_so3():
    H = random_se3(6, generator=torch.Generator().manual_seed(28)).reshape(2, 3, 4, 4)
    assert check_se3(H, "H0") is H
    assert check_so3(H[..., :3, :3], "R") is not None
    with pytest.raises(ValueError, match=r"check_se3: argument 'pose' must have shape"):
        check_se3(torch.eye(3), "pose")
    with pytest.raises(ValueError, match=r"'R_gt'.*\(4, 4\)"):
        check_so3(torch.eye(4), "R_gt")

    bad = H.clone()
    bad[1, 2, 0, 3] = float("nan")
    with pytest.raises(ValueError, match=r"'H0' has non-finite entries.*\[1, 2\]"):
        check_se3(bad, "H0")
    bad = H.clone()
    bad[0, 1, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="'H0.*non-finite"):
        check_se3(bad, "H0")
    with pytest.raises(ValueError, match="'R' has non-finite"):
        check_so3(bad[..., :3, :3], "R")

    scaled = H.clone()
    scaled[1, 0, :3, :3] *= 1.01  # not orthonormal
    with pytest.raises(ValueError, match=r"'H0\[\.\.\., :3, :3\]' is not a rotation at flat batch"
                                         r" index 3"):
        check_se3(scaled, "H0")
    reflection = H[..., :3, :3].clone()
    reflection[0, 0, :, 0] *= -1  # orthonormal, det = -1
    with pytest.raises(ValueError, match=r"'R' is not a rotation.*det = -1"):
        check_so3(reflection, "R")
    bottom = H.clone()
    bottom[0, 0, 3, 0] = 0.5
    with pytest.raises(ValueError, match="'H0' has a bottom row"):
        check_se3(bottom, "H0")
    # A float32 rotation rounded from float64 passes the default tolerance.
    check_so3(random_so3(100, dtype=torch.float64).float(), "R")


def test_constants_first_made_in_inference_mode_still_allow_gradients():
    lie._CONSTANTS.clear()
    with torch.inference_mode():  # as the reverse process runs
        lie.se3_log(lie.se3_exp(torch.full((1, 6), 0.2, dtype=torch.float64)))
    xi = torch.full((1, 6), 0.2, dtype=torch.float64, requires_grad=True)
    lie.se3_log(lie.se3_exp(xi)).sum().backward()
    assert torch.isfinite(xi.grad).all()


# ----------------------------------------------------------------------------- half precision

HALF_TOL = {torch.float16: 2e-3, torch.bfloat16: 2e-2}  # ~4 ulps of an O(1) entry


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision_is_finite_and_matches_float32(dtype):
    """Issue 11: identity and pure translations gave NaN in float16 (thresholds underflowed)."""
    g = torch.Generator().manual_seed(29)
    xi = torch.cat([torch.zeros(1, 6), torch.tensor([[0.1, -0.2, 0.3, 0.0, 0.0, 0.0]]),
                    0.5 * torch.randn(2, 6, generator=g)])  # identity, translation, generic
    H = lie.se3_exp(xi).to(dtype)
    w = torch.full((4,), 0.3)
    calls = [(lie.se3_exp, (xi,)), (lie.so3_exp, (xi[:, 3:],)), (lie.se3_log, (H,)),
             (lie.so3_log, (H[:, :3, :3],)), (lie.rotmat_to_quat, (H[:, :3, :3],)),
             (lie.se3_interpolate, (H, w)), (lie.se3_distance, (H, H))]
    for fn, args in calls:
        half = fn(*[a.to(dtype) for a in args])
        ref = fn(*[a.to(dtype).float() for a in args])  # the same half inputs, in float32
        assert half.dtype == dtype, fn.__name__
        assert torch.isfinite(half).all(), fn.__name__
        assert max_err(half, ref) <= HALF_TOL[dtype], fn.__name__
    assert max_err(lie.se3_log(H[:2]), xi[:2]) <= HALF_TOL[dtype]  # identity and translation
    x = xi.to(dtype).requires_grad_()
    lie.se3_log(lie.se3_exp(x)).sum().backward()
    assert x.grad.dtype == dtype and torch.isfinite(x.grad).all()


def test_is_rotation():
    R = random_so3(5, torch.Generator().manual_seed(30), dtype=torch.float64)
    assert is_rotation(R).tolist() == [True] * 5
    assert is_rotation(R.float()).all() and is_rotation(torch.eye(3)).shape == ()
    flip = torch.diag(torch.tensor([1.0, 1.0, -1.0]))
    bad = torch.stack([2 * torch.eye(3), flip, 1.01 * torch.eye(3), torch.zeros(3, 3),
                       torch.full((3, 3), math.nan), torch.eye(3).index_fill(0, torch.tensor([1]),
                                                                            math.inf)])
    assert is_rotation(bad).tolist() == [False] * 6
    assert is_rotation(1.01 * torch.eye(3), atol=0.03)  # the tolerance is the caller's
    assert is_rotation(R.reshape(5, 1, 3, 3).half()).shape == (5, 1)  # no det kernel in half
    torch.testing.assert_close(lie.so3_log(flip), torch.zeros(3))  # so3_log does not validate
    with pytest.raises(ValueError, match=r"is_rotation: argument 'R'.*\(4, 4\)"):
        is_rotation(torch.eye(4))
    with pytest.raises(TypeError, match="rotmat_to_quat: argument 'R'"):
        lie.rotmat_to_quat([[1.0, 0, 0], [0, 1, 0], [0, 0, 1]])


def test_se3_from_rt_torch_and_numpy():
    R = random_so3(2, torch.Generator().manual_seed(31), dtype=torch.float64).requires_grad_()
    t = torch.tensor([[0.1, 0.2, 0.3], [-1.0, 0.0, 2.0]], dtype=torch.float64)
    H = lie.se3_from_rt(R, t)
    assert H.shape == (2, 4, 4) and H.dtype == torch.float64
    assert torch.equal(H[:, :3, :3], R) and torch.equal(H[:, :3, 3], t)
    assert torch.equal(H[:, 3], torch.tensor([[0.0, 0, 0, 1]] * 2, dtype=torch.float64))
    H.sum().backward()
    assert torch.equal(R.grad, torch.ones(2, 3, 3, dtype=torch.float64))
    Rn, tn = R.detach().numpy()[0], t.numpy()[0]
    expected = np.eye(4)
    expected[:3, :3], expected[:3, 3] = Rn, tn
    Hn = lie.se3_from_rt(Rn, tn)
    assert isinstance(Hn, np.ndarray) and Hn.dtype == np.float64 and np.array_equal(Hn, expected)
