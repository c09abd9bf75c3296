"""The graders of notebook 06 accept correct answers, refuse the library's own functions and
reject wrong ones."""

import math

import torch

from minireg.exercises import ex06_rpmnet
from minireg.exercises.selftest import refuses as _refuses
from minireg.exercises.selftest import rejects as _rejects
from minireg.nets import common


def _angle_atan2(a, b):
    return torch.atan2(torch.linalg.cross(a, b).norm(dim=-1), (a * b).sum(-1))


def _angle_arccos(a, b):  # a careful arccos: clamped, and 0 for a zero vector
    norms = a.norm(dim=-1) * b.norm(dim=-1)
    cos = ((a * b).sum(-1) / norms.clamp(min=1e-30)).clamp(-1, 1)
    return torch.where(norms > 0, torch.arccos(cos), torch.zeros_like(cos))


def _ppf(angle):
    def ppf(p, n_p, q, n_q):
        d = q - p
        return torch.stack([angle(n_p, d), angle(n_q, d), angle(n_p, n_q), d.norm(dim=-1)], -1)
    return ppf


def _affinity(feat_x, feat_m, beta, alpha):
    return -beta[:, None, None] * (torch.cdist(feat_x, feat_m) ** 2 - alpha[:, None, None])


def _affinity_expanded(feat_x, feat_m, beta, alpha):  # |f|^2 + |g|^2 - 2 f.g
    d2 = (feat_x**2).sum(-1)[..., None] + (feat_m**2).sum(-1)[:, None] - 2 * feat_x @ feat_m.mT
    return -beta.view(-1, 1, 1) * (d2 - alpha.view(-1, 1, 1))


def test_ex06_1_accepts_correct_point_pair_features(capsys):
    assert ex06_rpmnet.check_point_pair_features(_ppf(_angle_atan2))
    assert ex06_rpmnet.check_point_pair_features(_ppf(_angle_arccos))
    assert "all checks PASSED" in capsys.readouterr().out


def _ppf_via_library(p, n_p, q, n_q):
    """The library's features of each pair, as the neighbourhood ``(p, q)`` of a 2-point cloud."""
    shape = p.shape[:-1]
    points = torch.stack([p.reshape(-1, 3), q.reshape(-1, 3)], 1)          # (M, 2, 3)
    normals = torch.stack([n_p.reshape(-1, 3), n_q.reshape(-1, 3)], 1)
    idx = torch.tensor([[1], [0]]).expand(len(points), 2, 1)               # each point's partner
    return common.point_pair_features(points, normals, idx)[1][:, 0, 0].reshape(*shape, 4)


def test_ex06_1_refuses_the_library(capsys):
    _refuses(ex06_rpmnet.check_point_pair_features, _ppf_via_library,
             "minireg.nets.common.point_pair_features", capsys)
    _refuses(ex06_rpmnet.check_point_pair_features, _ppf(common._angle),  # held in a closure
             "minireg.nets.common._angle", capsys)


def test_ex06_2_has_no_library_function_to_refuse():
    """RPMNet computes the affinities inline in its forward pass: nothing to forbid in 6.2."""
    assert not hasattr(common, "annealed_affinity")


def test_ex06_1_rejects_wrong_point_pair_features(capsys):
    def naive_arccos(a, b):  # NaN for the zero offset of a point paired with itself
        return torch.arccos((a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1)))

    def swapped(p, n_p, q, n_q):
        return _ppf(_angle_atan2)(p, n_p, q, n_q)[..., [1, 0, 2, 3]]

    def degrees(p, n_p, q, n_q):
        out = _ppf(_angle_atan2)(p, n_p, q, n_q)
        return torch.cat([out[..., :3] * 180 / math.pi, out[..., 3:]], -1)

    def squared_distance(p, n_p, q, n_q):
        out = _ppf(_angle_atan2)(p, n_p, q, n_q)
        return torch.cat([out[..., :3], out[..., 3:] ** 2], -1)

    def cosines(p, n_p, q, n_q):
        out = _ppf(_angle_atan2)(p, n_p, q, n_q)
        return torch.cat([out[..., :3].cos(), out[..., 3:]], -1)

    assert "NaN" in _rejects(ex06_rpmnet.check_point_pair_features, _ppf(naive_arccos), capsys)
    for wrong in (swapped, degrees, squared_distance, cosines):
        _rejects(ex06_rpmnet.check_point_pair_features, wrong, capsys)

    def mirrored_normal(p, n_p, q, n_q):  # uses -n_q: not the unsigned angle of the given normal
        return _ppf(_angle_atan2)(p, n_p, q, -n_q)

    out = _rejects(ex06_rpmnet.check_point_pair_features, mirrored_normal, capsys)
    assert "distinct points" in out


def test_ex06_2_accepts_correct_affinities(capsys):
    assert ex06_rpmnet.check_annealed_affinity(_affinity)
    assert ex06_rpmnet.check_annealed_affinity(_affinity_expanded)
    assert "all checks PASSED" in capsys.readouterr().out


def test_ex06_2_rejects_wrong_affinities(capsys):
    def unit_shortcut(feat_x, feat_m, beta, alpha):  # valid for unit features only
        return (2 * beta[:, None, None] * feat_x @ feat_m.mT
                - (beta * (2 - alpha))[:, None, None])

    def alpha_unscaled(feat_x, feat_m, beta, alpha):
        return -beta[:, None, None] * torch.cdist(feat_x, feat_m) ** 2 + alpha[:, None, None]

    def plain_distance(feat_x, feat_m, beta, alpha):
        return -beta[:, None, None] * (torch.cdist(feat_x, feat_m) - alpha[:, None, None])

    def sign_flipped(feat_x, feat_m, beta, alpha):
        return -_affinity(feat_x, feat_m, beta, alpha)

    out = _rejects(ex06_rpmnet.check_annealed_affinity, unit_shortcut, capsys)
    assert "unit features, as in RPMNet: PASSED" in out and "any length" in out
    for wrong in (alpha_unscaled, plain_distance, sign_flipped):
        _rejects(ex06_rpmnet.check_annealed_affinity, wrong, capsys)
