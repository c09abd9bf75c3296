"""The graders of notebooks 01-04 accept from-scratch answers, refuse the library's own functions
and reject wrong ones."""

import functools
import re
import types

import pytest
import torch

from minireg import ddpm, diffusion, lie, losses, metrics
from minireg.exercises import (
    ForbiddenCall,
    call_student,
    check,
    check_close,
    ex01_ddpm,
    ex02_lie,
    ex03_diffusion,
    ex04_reverse,
    grader,
)
from minireg.exercises.selftest import refuses as _refuses
from minireg.exercises.selftest import rejects as _rejects
from minireg.schedules import NoiseSchedule

# --- the framework ---------------------------------------------------------------------------

def test_check_prints_and_raises(capsys):
    assert check("x", True) is True
    assert capsys.readouterr().out == "x: PASSED\n"
    with pytest.raises(AssertionError, match="try again"):
        check("y", torch.tensor(False), "try again")
    assert capsys.readouterr().out == "y: FAILED: try again\n"


def test_check_close_reports_type_shape_nan_and_size_only(capsys):
    ref = torch.tensor([1.0, 2.0])
    for bad, msg in [([1.0, 2.0], "torch.Tensor"), (torch.ones(3), "shape"),
                     (torch.tensor([1.0, float("nan")]), "NaN"), (torch.tensor([1.0, 2.5]), "5.0e-01")]:
        with pytest.raises(AssertionError, match=re.escape(msg)):
            check_close("c", bad, ref, "hint")
    assert "2.0000" not in capsys.readouterr().out
    assert check_close("c", ref.double(), ref)


def test_call_student_maps_errors_and_protects_inputs():
    x = torch.zeros(3)

    def edits(a):
        a += 1
        return a

    call_student(edits, x)
    assert (x == 0).all()
    with pytest.raises(AssertionError, match="ZeroDivisionError"):
        call_student(lambda: 1 / 0)


def test_grader_rejects_a_non_callable():
    with pytest.raises(TypeError, match="pass your function"):
        ex01_ddpm.check_predict_x0(torch.zeros(3))


def _angle_via_log(Ra, Rb):
    return lie.so3_log(Ra.transpose(-1, -2) @ Rb).norm(dim=-1)


def test_forbidden_functions_are_restored_after_grading(capsys):
    originals = (lie.so3_log, lie.se3_log, ex02_lie.lie.so3_log, torch.linalg.inv, torch.inverse)
    _refuses(ex02_lie.check_rotation_angle, _angle_via_log, "minireg.lie.so3_log", capsys)
    _refuses(ex02_lie.check_se3_inverse, lambda H: H.inverse(), "torch.Tensor.inverse", capsys)
    assert (lie.so3_log, lie.se3_log, ex02_lie.lie.so3_log, torch.linalg.inv,
            torch.inverse) == originals
    assert "inverse" not in vars(torch.Tensor)  # the inherited method is back
    torch.testing.assert_close(torch.eye(3).inverse(), torch.eye(3))


def test_forbidden_name_in_the_students_globals_is_caught_and_restored(capsys):
    """A notebook's ``from minireg.lie import so3_log`` binds the function in its globals."""
    def student(Ra, Rb):
        return log(Ra.transpose(-1, -2) @ Rb).norm(dim=-1)  # noqa: F821 - a name of `namespace`

    namespace = {"so3_log": lie.so3_log, "log": lie.so3_log}
    student = types.FunctionType(student.__code__, namespace)  # as if defined in a notebook
    _refuses(ex02_lie.check_rotation_angle, student, "minireg.lie.so3_log", capsys)
    assert namespace["so3_log"] is lie.so3_log and namespace["log"] is lie.so3_log


def test_forbidden_call_caught_by_the_student_still_fails(capsys):
    def sneaky(Ra, Rb):
        try:
            return _angle_via_log(Ra, Rb)
        except Exception:  # noqa: BLE001 - a student hiding the refusal
            return _angle_clamped(Ra, Rb)

    _refuses(ex02_lie.check_rotation_angle, sneaky, "minireg.lie.so3_log", capsys)


def test_library_function_handed_in_directly_or_wrapped_is_refused(capsys):
    _refuses(ex02_lie.check_se3_inverse, torch.linalg.inv, "torch.linalg.inv", capsys)
    _refuses(ex04_reverse.check_l1_point_loss, functools.partial(losses.surrogate_l1_loss),
             "minireg.losses.surrogate_l1_loss", capsys)


def test_forbidden_call_message_names_exercise_and_function(capsys):
    @grader("9.9 toy", forbid=("minireg.lie.so3_log",))
    def check_toy(student_fn, label):
        call_student(student_fn, torch.eye(3)[None])

    with pytest.raises(AssertionError, match=r"exercise 9\.9 must not call minireg\.lie\.so3_log"):
        check_toy(lie.so3_log)
    assert "must not call minireg.lie.so3_log" in capsys.readouterr().out

    @grader("9.9 toy", forbid=("minireg.lie.so3_log",))
    def check_toy_direct(student_fn, label):  # a grader calling the student without call_student
        student_fn(torch.eye(3)[None])

    with pytest.raises(ForbiddenCall, match="exercise 9.9"):
        check_toy_direct(lambda R: lie.so3_log(R))


# --- 01 --------------------------------------------------------------------------------------

def _predict_x0(xt, t, eps, s):  # x_0 = (x_t - sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_bar_t)
    ab = s.alphas_cumprod[t][:, None]
    return (xt - (1 - ab).sqrt() * eps) / ab.sqrt()


def test_ex01_refuses_the_library(capsys):
    _refuses(ex01_ddpm.check_predict_x0, ddpm.predict_x0_from_eps,
             "minireg.ddpm.predict_x0_from_eps", capsys)

    def via_posterior(xt, t, eps, s):
        return ddpm.q_posterior(_predict_x0(xt, t, eps, s), xt, t, s)[0]

    def via_library_x0(xt, t, eps, s):  # the posterior mean from scratch, x_0 from the library
        x0 = ddpm.predict_x0_from_eps(xt, t, eps, s)
        return s.posterior_mean_coef1[t][:, None] * x0 + s.posterior_mean_coef2[t][:, None] * xt

    _refuses(ex01_ddpm.check_posterior_mean_from_eps, via_posterior, "minireg.ddpm.q_posterior",
             capsys)
    _refuses(ex01_ddpm.check_posterior_mean_from_eps, via_library_x0,
             "minireg.ddpm.predict_x0_from_eps", capsys)


def test_ex01_accepts_from_scratch_and_rejects_wrong(capsys):
    assert ex01_ddpm.check_predict_x0(_predict_x0)

    def via_own_x0(xt, t, eps, s):  # substitutes the student's own answer of 1.1
        x0 = _predict_x0(xt, t, eps, s)
        return s.posterior_mean_coef1[t][:, None] * x0 + s.posterior_mean_coef2[t][:, None] * xt

    def closed_form(xt, t, eps, s):  # mu = (x_t - beta_t / sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_t)
        b, a, ab = (s.betas[t][:, None], s.alphas[t][:, None], s.alphas_cumprod[t][:, None])
        return (xt - b / (1 - ab).sqrt() * eps) / a.sqrt()

    assert ex01_ddpm.check_posterior_mean_from_eps(via_own_x0)
    assert ex01_ddpm.check_posterior_mean_from_eps(closed_form)
    capsys.readouterr()

    def forgot_sqrt(xt, t, eps, s):
        ab = s.alphas_cumprod[t][:, None]
        return (xt - (1 - ab) * eps) / ab.sqrt()

    _rejects(ex01_ddpm.check_predict_x0, forgot_sqrt, capsys)
    _rejects(ex01_ddpm.check_posterior_mean_from_eps, lambda xt, t, eps, s: xt, capsys)


# --- 02 --------------------------------------------------------------------------------------

def _angle_clamped(Ra, Rb):
    tr = (Ra.transpose(-1, -2) @ Rb).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.arccos(((tr - 1) / 2).clamp(-1, 1))


def _inverse_by_hand(H):  # [[R^T, -R^T t], [0, 1]]
    R, t = H[..., :3, :3], H[..., :3, 3:]
    out = H.clone()
    out[..., :3, :3] = R.transpose(-1, -2)
    out[..., :3, 3:] = -R.transpose(-1, -2) @ t
    return out


def test_ex02_refuses_the_library(capsys):
    _refuses(ex02_lie.check_se3_inverse, lie.se3_inverse, "minireg.lie.se3_inverse", capsys)
    _refuses(ex02_lie.check_se3_inverse, lambda H: torch.linalg.inv(H), "torch.linalg.inv",
             capsys)
    _refuses(ex02_lie.check_se3_inverse, lambda H: torch.inverse(H), "torch.inverse", capsys)
    _refuses(ex02_lie.check_rotation_angle, _angle_via_log, "minireg.lie.so3_log", capsys)
    _refuses(ex02_lie.check_rotation_angle,  # se3_log's rotation part is so3_log
             lambda Ra, Rb: lie.se3_log(lie.se3_from_rt(Ra.mT @ Rb, Ra.new_zeros(len(Ra), 3)))
             [:, 3:].norm(dim=-1), "minireg.lie.se3_log", capsys)
    _refuses(ex02_lie.check_rotation_angle,
             lambda Ra, Rb: torch.deg2rad(metrics.rotation_error_deg(Ra, Rb)),
             "minireg.metrics.rotation_error_deg", capsys)


def test_ex02_accepts_from_scratch_and_rejects_wrong(capsys):
    assert ex02_lie.check_se3_inverse(_inverse_by_hand)
    assert ex02_lie.check_rotation_angle(_angle_clamped)
    capsys.readouterr()

    def transpose_only(H):  # forgets the translation
        out = H.clone()
        out[..., :3, :3] = H[..., :3, :3].transpose(-1, -2)
        out[..., :3, 3] = -H[..., :3, 3]
        return out

    _rejects(ex02_lie.check_se3_inverse, transpose_only, capsys)

    def unclamped(Ra, Rb):
        tr = (Ra.transpose(-1, -2) @ Rb).diagonal(dim1=-2, dim2=-1).sum(-1)
        return torch.arccos((tr - 1) / 2)

    assert "NaN" in _rejects(ex02_lie.check_rotation_angle, unclamped, capsys)
    _rejects(ex02_lie.check_rotation_angle, lambda Ra, Rb: (Ra - Rb).norm(dim=(-1, -2)), capsys)


# --- 03 --------------------------------------------------------------------------------------

def test_ex03_refuses_the_library(capsys):
    def via_interpolate(H0, t, s):
        return lie.se3_log(lie.se3_interpolate(H0, s.alphas_cumprod[t].sqrt()))[:, 3:].norm(dim=-1)

    def via_q_sample(H0, t, s):  # q_sample without noise is F(sqrt(alpha_bar_t); H0, I)
        F = diffusion.q_sample(H0, t, s, noise=torch.zeros(len(H0), 6, dtype=H0.dtype))
        return lie.so3_log(F[:, :3, :3]).norm(dim=-1)

    _refuses(ex03_diffusion.check_interpolated_angle, via_interpolate,
             "minireg.lie.se3_interpolate", capsys)
    _refuses(ex03_diffusion.check_interpolated_angle, via_q_sample, "minireg.diffusion.q_sample",
             capsys)


def test_ex03_accepts_from_scratch_and_rejects_wrong(capsys):
    """3.1 says "using minireg.lie": se3_interpolate and se3_log are allowed there."""
    def right_form(Ha, Hb, w):
        return lie.se3_interpolate(Hb @ lie.se3_inverse(Ha), w) @ Ha

    def left_form(Ha, Hb, w):  # H_a Exp(w Log(H_a^-1 H_b)): the same screw path
        return Ha @ lie.se3_exp(w[:, None] * lie.se3_log(lie.se3_inverse(Ha) @ Hb))

    assert ex03_diffusion.check_interpolate_between(right_form)
    assert ex03_diffusion.check_interpolate_between(left_form)

    def angle(H0, t, s):
        return s.alphas_cumprod[t].sqrt() * lie.so3_log(H0[:, :3, :3]).norm(dim=-1)

    assert ex03_diffusion.check_interpolated_angle(angle)
    capsys.readouterr()

    def separate_logs(Ha, Hb, w):
        w = w[:, None]
        return lie.se3_exp((1 - w) * lie.se3_log(Ha) + w * lie.se3_log(Hb))

    def matrix_blend(Ha, Hb, w):
        return (1 - w[:, None, None]) * Ha + w[:, None, None] * Hb

    _rejects(ex03_diffusion.check_interpolate_between, separate_logs, capsys)
    _rejects(ex03_diffusion.check_interpolate_between, matrix_blend, capsys)
    _rejects(ex03_diffusion.check_interpolated_angle,
             lambda H0, t, s: s.alphas_cumprod[t] * lie.so3_log(H0[:, :3, :3]).norm(dim=-1), capsys)


# --- 04 --------------------------------------------------------------------------------------

def test_ex04_refuses_the_library(capsys):
    def via_schedule(betas):
        s = NoiseSchedule(betas)
        return s.posterior_mean_coef1, s.posterior_mean_coef2, s.posterior_variance

    _refuses(ex04_reverse.check_posterior_coefficients, via_schedule,
             "minireg.schedules.NoiseSchedule", capsys)
    _refuses(ex04_reverse.check_l1_point_loss, losses.surrogate_l1_loss,
             "minireg.losses.surrogate_l1_loss", capsys)
    _refuses(ex04_reverse.check_l1_point_loss, lambda *a: losses.surrogate_l1_loss(*a),
             "minireg.losses.surrogate_l1_loss", capsys)


def _l1_loss(H_pred, H_true, X):  # Eq. 13: per point the L1 norm of the difference, then the mean
    diff = lie.transform_points(H_true, X) - lie.transform_points(H_pred, X)
    return diff.abs().sum(-1).mean()


def test_ex04_accepts_from_scratch_and_rejects_wrong(capsys):
    def coefficients(betas):
        alphas = 1 - betas
        abar = torch.cumprod(alphas, 0)
        prev = torch.cat([abar.new_ones(1), abar[:-1]])
        return (prev.sqrt() * betas / (1 - abar), alphas.sqrt() * (1 - prev) / (1 - abar),
                (1 - prev) / (1 - abar) * betas)

    assert ex04_reverse.check_posterior_coefficients(coefficients)
    assert ex04_reverse.check_posterior_coefficients(  # t = 1..T only is fine too
        lambda b: tuple(c[1:] for c in coefficients(b)))
    assert ex04_reverse.check_l1_point_loss(_l1_loss)
    capsys.readouterr()

    def swapped(betas):
        lam0, lam1, var = coefficients(betas)
        return lam1, lam0, var

    def l2_loss(H_pred, H_true, X):
        diff = lie.transform_points(H_true, X) - lie.transform_points(H_pred, X)
        return diff.norm(dim=-1).mean()

    def mean_over_coordinates(H_pred, H_true, X):
        diff = lie.transform_points(H_true, X) - lie.transform_points(H_pred, X)
        return diff.abs().mean()

    _rejects(ex04_reverse.check_posterior_coefficients, swapped, capsys)
    _rejects(ex04_reverse.check_posterior_coefficients, lambda b: coefficients(b)[:2], capsys)
    _rejects(ex04_reverse.check_l1_point_loss, l2_loss, capsys)
    _rejects(ex04_reverse.check_l1_point_loss, mean_over_coordinates, capsys)
