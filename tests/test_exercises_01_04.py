"""The graders of notebooks 01-04 accept the library's answers and reject wrong ones."""

import re

import pytest
import torch
from grading_helpers import _rejects

from minireg import ddpm, lie, losses
from minireg.exercises import (
    call_student,
    check,
    check_close,
    ex01_ddpm,
    ex02_lie,
    ex03_diffusion,
    ex04_reverse,
)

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


# --- 01 --------------------------------------------------------------------------------------

def test_ex01_accepts_library_and_rejects_wrong(capsys):
    assert ex01_ddpm.check_predict_x0(ddpm.predict_x0_from_eps)

    def via_posterior(xt, t, eps, s):
        return ddpm.q_posterior(ddpm.predict_x0_from_eps(xt, t, eps, s), xt, t, s)[0]

    def closed_form(xt, t, eps, s):  # mu = (x_t - beta_t / sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_t)
        b, a, ab = (s.betas[t][:, None], s.alphas[t][:, None], s.alphas_cumprod[t][:, None])
        return (xt - b / (1 - ab).sqrt() * eps) / a.sqrt()

    assert ex01_ddpm.check_posterior_mean_from_eps(via_posterior)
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


def test_ex02_accepts_library_and_rejects_wrong(capsys):
    assert ex02_lie.check_se3_inverse(lie.se3_inverse)
    assert ex02_lie.check_se3_inverse(torch.linalg.inv)
    assert ex02_lie.check_rotation_angle(
        lambda Ra, Rb: lie.so3_log(Ra.transpose(-1, -2) @ Rb).norm(dim=-1))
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

def test_ex03_accepts_library_and_rejects_wrong(capsys):
    def right_form(Ha, Hb, w):
        return lie.se3_interpolate(Hb @ lie.se3_inverse(Ha), w) @ Ha

    def left_form(Ha, Hb, w):  # H_a Exp(w Log(H_a^-1 H_b)): the same geodesic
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

def test_ex04_accepts_library_and_rejects_wrong(capsys):
    def coefficients(betas):
        alphas = 1 - betas
        abar = torch.cumprod(alphas, 0)
        prev = torch.cat([abar.new_ones(1), abar[:-1]])
        return (prev.sqrt() * betas / (1 - abar), alphas.sqrt() * (1 - prev) / (1 - abar),
                (1 - prev) / (1 - abar) * betas)

    assert ex04_reverse.check_posterior_coefficients(coefficients)
    assert ex04_reverse.check_posterior_coefficients(  # t = 1..T only is fine too
        lambda b: tuple(c[1:] for c in coefficients(b)))
    assert ex04_reverse.check_l1_point_loss(losses.surrogate_l1_loss)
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
