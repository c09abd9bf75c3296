"""The graders of notebook 09 accept hand-written answers, refuse the library's own functions and
reject the usual mistakes, without printing reference values."""

import functools
import math

import pytest
import torch

from minireg import lie
from minireg.exercises import ex09_eval
from minireg.exercises.selftest import refuses as _refuses
from minireg.exercises.selftest import rejects as _rejects
from minireg.metrics import add_error, map_at, map_per_object, pose_errors


def test_grader_refuses_a_non_callable():
    with pytest.raises(TypeError, match="pass your function"):
        ex09_eval.check_add_s(42)


# --- 9.1 map_per_object ------------------------------------------------------------------------

def _per_object_library(errors, obj_ids, thr):
    return {k: v[thr] for k, v in map_per_object(errors, obj_ids, thr).items()}


def _per_object_by_hand(errors, obj_ids, thr):
    out = {}
    for o in sorted(set(obj_ids.tolist())):
        e = errors[obj_ids == o]
        out[o] = sum(1 for v in e.tolist() if v < thr) / len(e)  # NaN < thr is False
    return out


def test_map_per_object_refuses_the_library(capsys):
    _refuses(ex09_eval.check_map_per_object, _per_object_library, "minireg.metrics.map_per_object",
             capsys)
    _refuses(ex09_eval.check_map_per_object,  # map_at on each object's errors
             lambda e, ids, t: {o: map_at(e[ids == o], t)[t] for o in ids.unique().tolist()},
             "minireg.metrics.map_at", capsys)


def test_map_per_object_accepts_by_hand(capsys):
    assert ex09_eval.check_map_per_object(_per_object_by_hand)
    assert ex09_eval.check_map_per_object(  # tensor values and tensor keys are accepted too
        lambda e, ids, t: {o: (e[ids == o] < t).double().mean() for o in ids.unique()})
    assert "all checks PASSED" in capsys.readouterr().out


def test_map_per_object_rejects_wrong(capsys):
    def at_or_below(e, ids, t):
        return {o: (e[ids == o] <= t).double().mean().item() for o in ids.unique().tolist()}

    def nan_dropped(e, ids, t):  # failed predictions left out of the denominator
        out = {}
        for o in ids.unique().tolist():
            v = e[(ids == o) & e.isfinite()]
            out[o] = (v < t).double().mean().item()
        return out

    def by_position(e, ids, t):  # keys 0, 1, 2 instead of the object ids
        return {i: v for i, v in enumerate(_per_object_by_hand(e, ids, t).values())}

    def pooled(e, ids, t):
        frac = (e < t).double().mean().item()
        return {o: frac for o in ids.unique().tolist()}

    assert "strict" in _rejects(ex09_eval.check_map_per_object, at_or_below, capsys)
    assert "denominator" in _rejects(ex09_eval.check_map_per_object, nan_dropped, capsys)
    assert "ids as keys" in _rejects(ex09_eval.check_map_per_object, by_position, capsys)
    _rejects(ex09_eval.check_map_per_object, pooled, capsys)
    _rejects(ex09_eval.check_map_per_object, lambda e, ids, t: list(range(3)), capsys)


# --- 9.2 add_s ---------------------------------------------------------------------------------

def _add_s_by_hand(H_hat, H, m):
    X = m @ H_hat[:, :3, :3].transpose(1, 2) + H_hat[:, None, :3, 3]  # (B, M, 3)
    Y = m @ H[:, :3, :3].transpose(1, 2) + H[:, None, :3, 3]
    return (X[:, :, None] - Y[:, None]).norm(dim=-1).amin(-1).mean(-1)


def test_add_s_refuses_the_library(capsys):
    _refuses(ex09_eval.check_add_s, lambda a, b, m: add_error(a, b, m, symmetric=True),
             "minireg.metrics.add_error", capsys)
    _refuses(ex09_eval.check_add_s, functools.partial(add_error, symmetric=True),
             "minireg.metrics.add_error", capsys)

    def via_pose_errors(H_hat, H, m):
        sample = {"H0": H, "source_centroid": H.new_zeros(len(H), 3),
                  "model": m.expand(len(H), -1, -1), "symmetric": True}
        return pose_errors(H_hat, sample).add_cm / 100

    _refuses(ex09_eval.check_add_s, via_pose_errors, "minireg.metrics.pose_errors", capsys)


def test_add_s_accepts_by_hand(capsys):
    assert ex09_eval.check_add_s(_add_s_by_hand)
    assert ex09_eval.check_add_s(  # via minireg.lie and torch.cdist
        lambda a, b, m: torch.cdist(lie.transform_points(a, m),
                                    lie.transform_points(b, m)).amin(-1).mean(-1))
    assert "all checks PASSED" in capsys.readouterr().out


def test_add_s_rejects_wrong(capsys):
    def add(H_hat, H, m):  # index-matched ADD
        X = lie.transform_points(H_hat, m.expand(len(H), -1, -1))
        return (X - lie.transform_points(H, m.expand(len(H), -1, -1))).norm(dim=-1).mean(-1)

    def wrong_direction(H_hat, H, m):  # for each ground-truth point, the closest prediction
        return torch.cdist(lie.transform_points(H, m),
                           lie.transform_points(H_hat, m)).amin(-1).mean(-1)

    def max_not_mean(H_hat, H, m):
        return torch.cdist(lie.transform_points(H_hat, m),
                           lie.transform_points(H, m)).amin(-1).amax(-1)

    assert "closest point" in _rejects(ex09_eval.check_add_s, add, capsys)
    _rejects(ex09_eval.check_add_s, wrong_direction, capsys)
    _rejects(ex09_eval.check_add_s, max_not_mean, capsys)
    _rejects(ex09_eval.check_add_s, lambda a, b, m: 0.0, capsys)


def test_cylinder_fixture_is_symmetric_under_10_degree_turns():
    cyl = ex09_eval._cylinder()
    assert cyl.shape == (576, 3) and cyl.dtype == torch.float64
    turned = lie.transform_points(ex09_eval._about_z(40.0), cyl)
    assert torch.cdist(turned, cyl).amin(-1).max() < 1e-7           # same set of points
    assert (turned - cyl).norm(dim=-1).mean() > 0.02                # but every point moved
    assert math.isclose(cyl[:, 2].abs().max().item(), 0.06)
