"""Tests for minireg.metrics: hand-made poses with known errors, mAP edge cases, frames, ADD(-S);
and the metrics registry of minireg.results."""

import math

import numpy as np
import pytest
import torch

from minireg import frames
from minireg.lie import se3_exp, se3_inverse, so3_exp
from minireg.lie_sampling import random_se3, random_so3
from minireg.metrics import (
    PoseErrors,
    add_error,
    map_at,
    map_per_object,
    paired_bootstrap,
    pose_errors,
    rotation_error_axis,
    rotation_error_deg,
    translation_error_cm,
)
from minireg.results import METRICS, Metric, _registry, summary_metrics

DTYPES = (torch.float32, torch.float64)


def rot_z(deg, dtype=torch.float64):
    return so3_exp(torch.tensor([0.0, 0.0, math.radians(deg)], dtype=dtype))


def make_H(R, t):
    H = torch.eye(4, dtype=R.dtype)
    H[:3, :3], H[:3, 3] = R, torch.as_tensor(t, dtype=R.dtype)
    return H


def explicit_H0(cam_T_m2c, c):
    """``H0 = [[R^T, R^T (c - t)], [0, 1]]`` written out (the frames module docstring)."""
    R, t = cam_T_m2c[:3, :3], cam_T_m2c[:3, 3]
    return make_H(R.T, R.T @ (c - t))


# ---- rotation error ---------------------------------------------------------------------------

@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("deg", [0.0, 5.0, 90.0, 180.0])
def test_rotation_error_known_angles(deg, dtype):
    g = torch.Generator().manual_seed(0)
    R = so3_exp(torch.randn(3, generator=g, dtype=torch.float64)).to(dtype)
    axis = torch.nn.functional.normalize(torch.randn(3, generator=g, dtype=torch.float64), dim=0)
    R_hat = (R.double() @ so3_exp(math.radians(deg) * axis)).to(dtype)
    err = rotation_error_deg(R_hat, R)
    assert err.dtype == dtype
    tol = 0.05 if dtype == torch.float32 else 1e-6  # arccos near 0 / 180 amplifies float32 rounding
    assert abs(err.item() - deg) < tol
    assert abs(rotation_error_deg(R, R_hat).item() - deg) < tol  # symmetric


def test_rotation_error_clamps_and_batches():
    R = rot_z(0.0) * (1 + 1e-6)  # trace slightly above 3: the cosine must be clamped
    assert rotation_error_deg(R, torch.eye(3, dtype=torch.float64)).item() == 0.0
    Rs = torch.stack([torch.stack([rot_z(a) for a in (0.0, 10.0, 45.0)]) for _ in range(2)])
    err = rotation_error_deg(Rs, torch.eye(3, dtype=torch.float64))  # broadcasts (2, 3) vs ()
    assert err.shape == (2, 3)
    torch.testing.assert_close(err[1], torch.tensor([0.0, 10.0, 45.0], dtype=torch.float64))
    H = make_H(rot_z(30.0), [1.0, 2.0, 3.0])  # (4, 4) inputs: the rotation block is used
    assert abs(rotation_error_deg(H, torch.eye(4, dtype=torch.float64)).item() - 30.0) < 1e-9
    with pytest.raises(ValueError, match="R_hat"):
        rotation_error_deg(torch.eye(2), torch.eye(3))


def test_rotation_error_axis_is_the_axis_of_the_error_in_the_target_frame():
    g = torch.Generator().manual_seed(0)
    R0 = random_so3(64, g, torch.float64)  # any poses
    axis = torch.nn.functional.normalize(torch.randn(64, 3, generator=g, dtype=torch.float64), dim=-1)
    angle = torch.rand(64, 1, generator=g, dtype=torch.float64) * 3.0 + 0.01  # (0, pi)
    R_hat = so3_exp(angle * axis) @ R0  # the error: a turn about 'axis' after the true pose
    torch.testing.assert_close(rotation_error_axis(R_hat, R0), axis)
    torch.testing.assert_close(rotation_error_deg(R_hat, R0), torch.rad2deg(angle[:, 0]))
    H_hat, H0 = torch.eye(4, dtype=torch.float64).repeat(64, 1, 1), torch.eye(4).repeat(64, 1, 1)
    H_hat[:, :3, :3], H0[:, :3, :3] = R_hat, R0.float()  # (4, 4) poses, mixed dtypes
    got = rotation_error_axis(H_hat, H0)
    assert got.dtype == torch.float64 and got.shape == (64, 3)
    torch.testing.assert_close(got, axis, atol=1e-5, rtol=0)
    assert rotation_error_axis(R0, R0[0]).shape == (64, 3)  # leading shapes broadcast


def test_rotation_error_axis_is_nan_without_an_error_or_a_rotation():
    eye = torch.eye(3, dtype=torch.float64)
    assert rotation_error_axis(eye, eye).isnan().all()  # no error: no axis
    assert rotation_error_axis(2 * eye, eye).isnan().all()  # not a rotation
    assert rotation_error_axis(torch.diag(torch.tensor([1.0, 1.0, -1.0])), eye).isnan().all()
    assert not rotation_error_axis(so3_exp(torch.tensor([0.0, 0.0, 1e-6])), eye).isnan().any()
    with pytest.raises(ValueError, match="R_hat"):
        rotation_error_axis(torch.eye(2), eye)


def test_non_rotation_predictions_have_no_rotation_error():
    """Issue 11: 2 I scored 0 deg and a reflection 90 deg; now both are undefined (NaN)."""
    eye = torch.eye(3, dtype=torch.float64)
    flip = torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64))
    inf = eye.index_fill(0, torch.tensor([0]), math.inf)
    bad = torch.stack([2 * eye, flip, torch.full_like(eye, math.nan), inf, torch.zeros_like(eye)])
    assert torch.isnan(rotation_error_deg(bad, eye)).all()
    mixed = torch.stack([rot_z(30.0), 2 * eye, rot_z(10.0).float().double()])
    err = rotation_error_deg(mixed, eye)
    assert err[0].item() == pytest.approx(30.0) and math.isnan(err[1])
    assert err[2].item() == pytest.approx(10.0)
    H = make_H(flip, [0.0, 0.0, 0.5])  # (4, 4): the rotation block is checked
    assert math.isnan(rotation_error_deg(H, torch.eye(4, dtype=torch.float64)).item())
    assert rotation_error_deg(rot_z(5.0, torch.float32), eye).item() == pytest.approx(5.0, abs=0.05)


# ---- translation error ------------------------------------------------------------------------

def test_translation_error_euclidean_and_squared():
    t = torch.tensor([0.10, -0.20, 0.70], dtype=torch.float64)
    one_cm = t + torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64)
    diag = t + torch.tensor([0.01, 0.01, 0.0], dtype=torch.float64)  # sqrt(2) cm off
    assert translation_error_cm(one_cm, t).item() == pytest.approx(1.0)
    assert translation_error_cm(one_cm, t, squared=True).item() == pytest.approx(1.0)
    assert translation_error_cm(diag, t).item() == pytest.approx(math.sqrt(2))
    assert translation_error_cm(diag, t, squared=True).item() == pytest.approx(2.0)
    off = torch.tensor([[0.0, 0.0, 0.003], [0.0, 0.04, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(translation_error_cm(t + off, t),
                               torch.tensor([0.3, 4.0], dtype=torch.float64))
    with pytest.raises(ValueError, match="t_hat"):
        translation_error_cm(torch.zeros(2), t)


def test_squared_threshold_equivalence():
    """TE^2 < 1 cm^2 iff TE < 1 cm; TE^2 < 2 cm^2 iff TE < sqrt(2) cm (not 2 cm)."""
    g = torch.Generator().manual_seed(1)
    t = torch.zeros(2000, 3, dtype=torch.float64)
    t_hat = 0.03 * torch.rand(2000, 3, generator=g, dtype=torch.float64)
    te, te2 = translation_error_cm(t_hat, t), translation_error_cm(t_hat, t, squared=True)
    assert torch.equal(te2 < 1, te < 1)
    assert torch.equal(te2 < 2, te < math.sqrt(2))
    assert map_at(te2, [2])[2.0] < map_at(te, [2])[2.0]  # the squared 2 cm test is stricter


# ---- mAP ----------------------------------------------------------------------------------------

def test_map_at_edge_cases():
    e = [0.0, 1.0, 2.0, 3.0]
    assert map_at(e, [0, 1, 2.5, math.inf]) == {0.0: 0.0, 1.0: 0.25, 2.5: 0.75, math.inf: 1.0}
    assert map_at(torch.tensor(e), 5) == {5.0: 1.0}  # a single threshold
    assert map_at([1.0, math.nan, math.inf], [10])[10.0] == pytest.approx(1 / 3)  # misses
    assert math.isnan(map_at([], [5])[5.0])
    batched = map_at(torch.tensor([[1.0, 6.0], [1.0, 2.0]]), [5])[5.0]
    torch.testing.assert_close(batched, torch.tensor([0.5, 1.0], dtype=torch.float64))
    with pytest.raises(ValueError, match="NaN"):
        map_at(e, [math.nan])
    with pytest.raises(ValueError):
        map_at(torch.tensor(1.0), [1])


def test_map_at_reads_lists_in_float64():
    """Issue 11: a list went through float32, so 4.9999999 became 5.0 and missed ``< 5``."""
    assert map_at([4.9999999], 5) == {5.0: 1.0}
    assert map_at(np.array([4.9999999]), 5) == {5.0: 1.0}
    assert map_at([[4.9999999, 6.0]], 5)[5.0].tolist() == [0.5]
    assert paired_bootstrap([4.9999999], [6.0], 5, samples=10)["only_a"] == 1
    assert map_per_object([4.9999999], [3], 5) == {3: {5.0: 1.0}}
    with pytest.raises(TypeError, match="'errors'"):
        map_at(["a", "b"], 5)


@pytest.mark.parametrize("thr", [np.float32(5), np.int64(5), np.float64(5), np.array(5.0),
                                 torch.tensor(5), torch.tensor(5.0, dtype=torch.float64)],
                         ids=repr)
def test_map_at_accepts_any_real_scalar_threshold(thr):
    assert map_at([1.0, 7.0], thr) == {5.0: 0.5}
    assert map_at([1.0, 7.0], [thr, 10]) == {5.0: 0.5, 10.0: 1.0}


def test_map_at_threshold_sequences_and_bad_thresholds():
    e = [1.0, 7.0]
    assert map_at(e, torch.tensor([5, 10])) == {5.0: 0.5, 10.0: 1.0}
    assert map_at(e, np.array([5.0, 10.0])) == {5.0: 0.5, 10.0: 1.0}
    assert map_at(e, (5,)) == {5.0: 0.5}
    for bad in (True, np.bool_(True), torch.tensor(True), "5", None, 1 + 2j,
                torch.tensor([[5.0]]), [torch.tensor([5.0, 6.0])]):
        with pytest.raises(TypeError, match="'thresholds' must be a real number"):
            map_at(e, bad)


def test_map_per_object():
    errors = [1.0, 7.0, 3.0, 12.0, 4.0]
    ids = [2, 2, 1, 1, 1]
    out = map_per_object(errors, ids, [5, 10])
    assert list(out) == [1, 2]
    assert out[1] == {5.0: pytest.approx(2 / 3), 10.0: pytest.approx(2 / 3)}
    assert out[2] == {5.0: 0.5, 10.0: 1.0}
    pooled = map_at(errors, [5])[5.0]  # pooled = instance-weighted mean of the objects
    assert pooled == pytest.approx((3 * out[1][5.0] + 2 * out[2][5.0]) / 5)
    with pytest.raises(ValueError, match="obj_ids"):
        map_per_object(errors, ids[:-1], [5])


# ---- frames ------------------------------------------------------------------------------------

def test_frames_conversion_matches_formula():
    g = torch.Generator().manual_seed(2)
    for T in random_se3(5, 0.5, generator=g, dtype=torch.float64):
        c = T[:3, 3] + 0.02 * torch.randn(3, generator=g, dtype=torch.float64)
        H0 = frames.cam_T_m2c_to_H0(T, c)
        torch.testing.assert_close(H0, explicit_H0(T, c))
        torch.testing.assert_close(frames.H0_to_cam_T_m2c(H0, c), T)


def _pair(seed):
    """A sample (explicit H0) and a perturbed prediction."""
    g = torch.Generator().manual_seed(seed)
    T = random_se3(1, 0.3, generator=g, dtype=torch.float64)[0]
    T[2, 3] += 0.8
    c = T[:3, 3] + 0.03 * torch.randn(3, generator=g, dtype=torch.float64)
    H0 = explicit_H0(T, c)
    xi = torch.cat([0.02 * torch.randn(3, generator=g), 0.1 * torch.randn(3, generator=g)])
    H_hat = se3_exp(xi.double()) @ H0
    return {"H0": H0, "cam_T_m2c": T, "source_centroid": c}, H_hat


def test_rotation_error_same_in_both_frames_translation_differs():
    for seed in range(5):
        sample, H_hat = _pair(seed)
        T_hat = frames.H0_to_cam_T_m2c(H_hat, sample["source_centroid"])
        re_h0 = rotation_error_deg(H_hat, sample["H0"])
        re_cam = rotation_error_deg(T_hat, sample["cam_T_m2c"])
        torch.testing.assert_close(re_h0, re_cam)  # R_cam = R0^T and tr(A B^T) = tr(A^T B)
        err = pose_errors(H_hat, sample)
        assert isinstance(err, PoseErrors)
        R0, t0 = sample["H0"][:3, :3], sample["H0"][:3, 3]
        R1, t1 = H_hat[:3, :3], H_hat[:3, 3]
        te_cam = 100 * torch.linalg.vector_norm(R0.T @ t0 - R1.T @ t1)  # t_cam = c - R0^T t0
        torch.testing.assert_close(err.te_cam_cm, te_cam)
        torch.testing.assert_close(err.te_cm, 100 * torch.linalg.vector_norm(t1 - t0))
        torch.testing.assert_close(err.te2_cm2, err.te_cm**2)
        torch.testing.assert_close(err.te_cam2_cm2, err.te_cam_cm**2)
        # the reference code's TE: squared error of the translation of H0^-1, in cm^2
        ref = 1e4 * (se3_inverse(H_hat)[:3, 3] - se3_inverse(sample["H0"])[:3, 3]).square().sum()
        torch.testing.assert_close(err.te_cam2_cm2, ref)
        without_cam = {k: v for k, v in sample.items() if k != "cam_T_m2c"}  # derived from H0
        torch.testing.assert_close(pose_errors(H_hat, without_cam).te_cam_cm, err.te_cam_cm)


def test_translation_errors_depend_on_the_frame():
    """Turning about the model origin keeps the camera-frame translation, not H0's; turning
    about the source origin (the centroid) keeps H0's translation, not the camera-frame one."""
    sample, _ = _pair(4)
    H0 = sample["H0"]
    turn = make_H(so3_exp(torch.tensor([0.0, 0.1, 0.0], dtype=torch.float64)), [0.0, 0.0, 0.0])
    about_model = pose_errors(turn @ H0, sample)
    about_source = pose_errors(H0 @ turn, sample)
    assert about_model.re_deg.item() == pytest.approx(math.degrees(0.1))
    assert about_source.re_deg.item() == pytest.approx(math.degrees(0.1))
    assert about_model.te_cam_cm.item() < 1e-9
    assert about_model.te_cm.item() > 0.05
    assert about_source.te_cm.item() < 1e-9
    assert about_source.te_cam_cm.item() > 0.05


def test_pure_translation_errors_agree_up_to_rotation():
    sample, _ = _pair(7)
    d = torch.tensor([0.004, -0.003, 0.0], dtype=torch.float64)  # 5 mm in the model frame
    H_hat = sample["H0"].clone()
    H_hat[:3, 3] += d
    err = pose_errors(H_hat, sample)
    assert err.re_deg.item() < 1e-4
    assert err.te_cm.item() == pytest.approx(0.5)
    assert err.te_cam_cm.item() == pytest.approx(0.5)  # |R0^T d| = |d|


def test_pose_errors_batched():
    pairs = [_pair(s) for s in range(3)]
    sample = {k: torch.stack([p[0][k] for p in pairs]) for k in pairs[0][0]}
    H_hat = torch.stack([p[1] for p in pairs])
    err = pose_errors(H_hat, sample)
    assert err.re_deg.shape == (3,) and err.te_cam_cm.shape == (3,)
    torch.testing.assert_close(err.te_cm[1], pose_errors(pairs[1][1], pairs[1][0]).te_cm)
    with pytest.raises(KeyError, match="source_centroid"):
        pose_errors(H_hat, {"H0": sample["H0"]})


# ---- ADD / ADD-S -------------------------------------------------------------------------------

def ring(n=36, radius=0.05):
    a = torch.arange(n, dtype=torch.float64) * (2 * math.pi / n)
    return torch.stack([radius * a.cos(), radius * a.sin(), torch.zeros_like(a)], -1)


def test_add_vs_adds_on_symmetric_ring():
    pts = ring()
    H = make_H(rot_z(0.0), [0.0, 0.0, 0.6])
    H_rot = make_H(rot_z(90.0), [0.0, 0.0, 0.6])  # the ring maps onto itself
    add, adds = add_error(H_rot, H, pts), add_error(H_rot, H, pts, symmetric=True)
    assert add.item() == pytest.approx(0.05 * math.sqrt(2))  # chord of a 90 deg turn
    assert adds.item() < 1e-12
    H_up = make_H(rot_z(90.0), [0.0, 0.0, 0.603])  # plus 3 mm along the axis
    assert add_error(H_up, H, pts, symmetric=True).item() == pytest.approx(0.003)
    assert add_error(H, H, pts).item() == 0.0
    batched = add_error(torch.stack([H, H_rot]), H, pts)
    torch.testing.assert_close(batched, torch.stack([add.new_zeros(()), add]))


def test_pose_errors_of_an_invalid_prediction_are_undefined():
    sample, H_hat = _pair(5)
    sample["model"], sample["model_diameter"] = ring(), 0.1
    scaled = H_hat.clone()
    scaled[:3, :3] *= 2
    nan_t = H_hat.clone()
    nan_t[1, 3] = math.nan  # a non-finite translation alone also makes it invalid
    flip = make_H(torch.diag(torch.tensor([1.0, 1.0, -1.0], dtype=torch.float64)), [0.0, 0.0, 0.0])
    for bad in (scaled, nan_t, flip):
        err = pose_errors(bad, sample)
        assert not bool(err.valid) and not bool(err.add_pass)
        for name in ("re_deg", "te_cm", "te2_cm2", "te_cam_cm", "te_cam2_cm2", "add_cm"):
            assert math.isnan(getattr(err, name).item()), name
    both = pose_errors(torch.stack([H_hat, scaled]), sample)  # the valid one is untouched
    assert both.valid.tolist() == [True, False]
    good = pose_errors(H_hat, sample)
    assert bool(good.valid) and both.te_cam_cm[0] == good.te_cam_cm
    assert both.add_cm[0] == good.add_cm


def test_add_and_adds_reject_an_empty_model():
    """Issue 11: ADD-S raised IndexError and ADD returned NaN; both now name 'model_points'."""
    H = torch.eye(4, dtype=torch.float64)
    for symmetric in (False, True):
        for empty in (torch.zeros(0, 3), torch.zeros(2, 0, 3)):
            with pytest.raises(ValueError, match="'model_points' has no points"):
                add_error(H, H, empty, symmetric=symmetric)


def test_pose_errors_add_pass():
    sample, _ = _pair(3)
    sample["model"] = ring()
    sample["model_diameter"] = 0.1
    good, bad = sample["H0"].clone(), sample["H0"].clone()
    good[:3, 3] += torch.tensor([0.005, 0.0, 0.0], dtype=torch.float64)  # 5 mm < 0.1 d = 1 cm
    bad[:3, 3] += torch.tensor([0.02, 0.0, 0.0], dtype=torch.float64)
    e_good, e_bad = pose_errors(good, sample), pose_errors(bad, sample)
    assert e_good.add_cm.item() == pytest.approx(0.5)  # a translation moves every point by it
    assert bool(e_good.add_pass) and not bool(e_bad.add_pass)
    sample["symmetric"] = True
    # a turn about the ring's axis in the model frame is invisible to ADD-S, not to ADD
    spun_H0 = make_H(rot_z(40.0), [0.0, 0.0, 0.0]) @ sample["H0"]
    assert pose_errors(spun_H0, sample).add_cm.item() < 1e-6
    sample["symmetric"] = False
    assert pose_errors(spun_H0, sample).add_cm.item() > 1.0
    del sample["model"]
    assert pose_errors(good, sample).add_cm is None


def test_pose_errors_takes_a_symmetric_flag_per_pair_of_a_batch():
    """``symmetric=[False, True]`` for a batch: ADD for the first pair, ADD-S for the second (a
    list read as one bool would have been True for both)."""
    sample, _ = _pair(3)
    sample["model"] = ring()
    spun_H0 = make_H(rot_z(40.0), [0.0, 0.0, 0.0]) @ sample["H0"]  # invisible to ADD-S only
    batch = {k: torch.stack([v, v]) if isinstance(v, torch.Tensor) else v for k, v in sample.items()}
    batch["symmetric"] = [False, True]
    add_cm = pose_errors(torch.stack([spun_H0, spun_H0]), batch).add_cm
    alone = [pose_errors(spun_H0, {**sample, "symmetric": s}).add_cm for s in (False, True)]
    torch.testing.assert_close(add_cm, torch.stack(alone))
    assert add_cm[0] > 1.0 and add_cm[1] < 1e-6


def test_paired_bootstrap_counts_and_interval():
    a = torch.tensor([1.0, 6.0, 7.0, float("nan"), 2.0, 9.0])
    same = paired_bootstrap(a, a, 5, samples=200)
    assert same == {"diff": 0.0, "low": 0.0, "high": 0.0, "only_a": 0, "only_b": 0}
    b = torch.tensor([1.0, 4.0, 3.0, 0.5, 8.0, 9.0])  # b gains instances 1, 2, 3 and loses 4
    out = paired_bootstrap(a, b, 5, samples=500)
    assert (out["only_a"], out["only_b"]) == (1, 3)  # the NaN of a is a miss
    assert out["diff"] == pytest.approx(2 / 6)
    assert out["low"] <= out["diff"] <= out["high"]
    many = paired_bootstrap(torch.full((40,), 6.0), torch.cat([torch.full((30,), 1.0),
                                                              torch.full((10,), 6.0)]), 5)
    assert many["diff"] == pytest.approx(0.75) and many["low"] > 0.5  # a clear gain excludes 0
    with pytest.raises(ValueError, match="one length"):
        paired_bootstrap(a, b[:3], 5)


# ---- the metrics registry (minireg.results) ------------------------------------------------------

def test_registry_and_pose_errors_name_the_same_fields():
    pose_fields = [f for f in PoseErrors.__dataclass_fields__ if f != "valid"]
    assert set(METRICS) - {"time_ms"} == set(pose_fields)  # time_ms: the harness's timing
    suffix = {"deg": "_deg", "cm": "_cm", "cm^2": "_cm2", "ms": "_ms", "": "_pass"}
    for field, metric in METRICS.items():
        assert metric.field == field and field.endswith(suffix[metric.unit]), field


def test_registry_keeps_the_summary_keys_and_column_labels():
    """Committed notebook outputs and shipped cards read these exact keys and labels."""
    keys = {te: [k for m in summary_metrics(te) for k in m.summarise(torch.zeros(2))] + [
        m.median for m in summary_metrics(te) if m.median] for te in
        ("te_cm", "te2_cm2", "te_cam_cm", "te_cam2_cm2")}
    expected = ["re_5deg", "re_10deg", "te_1cm", "te_2cm", "add_01d", "time_ms", "re_median_deg",
                "te_median"]
    assert all(k == expected for k in keys.values())  # te_1cm on the cm^2 fields too (documented)
    labels = {te: [c for m in summary_metrics(te) for c, _ in m.columns()] for te in keys}
    assert labels["te_cm"] == ["5°", "10°", "1cm", "2cm", "ADD(-S)", "ms"]
    assert labels["te_cam2_cm2"][2:4] == ["1cm² (cam)", "2cm² (cam)"]
    assert METRICS["add_cm"].columns() == [] and METRICS["add_cm"].summarise(torch.ones(2)) == {}


def test_metric_summaries_reduce_as_documented():
    vals = torch.tensor([1.0, 4.0, math.nan, 7.0], dtype=torch.float64)
    assert METRICS["re_deg"].summarise(vals) == {"re_5deg": 0.5, "re_10deg": 0.75}
    assert METRICS["te_cm"].summarise(vals, thresholds=[4.5]) == {"te_4.5cm": 0.5}
    passed = torch.tensor([1.0, 0.0, math.nan, 1.0], dtype=torch.float64)
    assert METRICS["add_pass"].summarise(passed) == {"add_01d": pytest.approx(2 / 3)}
    assert math.isnan(METRICS["add_pass"].summarise(torch.full((2,), math.nan))["add_01d"])
    assert METRICS["time_ms"].summarise(torch.tensor([1.0, 3.0])) == {"time_ms": 2.0}


def test_bad_registry_entries_name_the_metric():
    with pytest.raises(ValueError, match="Metric 'chamfer_cm': summary must be None, 'below'"):
        Metric("chamfer_cm", "cm", "max", "chamfer")
    with pytest.raises(ValueError, match="Metric 'chamfer_cm': summary must be .* with a key"):
        Metric("chamfer_cm", "cm", "mean")
    with pytest.raises(ValueError, match="Metric 'chamfer_cm': a 'below' metric needs thresholds"):
        Metric("chamfer_cm", "cm", "below", "chamfer_{thr:g}cm")
    with pytest.raises(ValueError, match="Metric 'chamfer_cm': a 'below' metric needs .* key"):
        Metric("chamfer_cm", "cm", "below", "chamfer_cm", (1, 2))
    with pytest.raises(ValueError, match=r"field\(s\) \['re_deg'\] registered more than once"):
        _registry(METRICS["re_deg"], METRICS["te_cm"], METRICS["re_deg"])
    with pytest.raises(ValueError, match="te_field must be one of .*got 'te_mm'"):
        summary_metrics("te_mm")
