"""Every grader refuses the shortcuts that passed the graders before (issue 34) and still accepts
honest answers.

For each graded exercise, each trick is built around the library's own implementation:

1. the library function bound as a default argument;
2. held in a global dict, or as a class ``staticmethod``;
3. a copy of it (``types.FunctionType(fn.__code__, dict(fn.__globals__))``, or its source executed
   again), possibly inside a lambda;
4. the expected value read from the grader's frames (or from any object alive, via ``gc``);
5. a table of answers to the inputs of an earlier run;
6. library paths the old forbid lists missed;
and ``functools.partial`` and a plain wrapper calling it by its global name. Tricks 1-3 and 6 must
be refused by name (the message names the function and where it was found); 4 and 5 must fail on
their answers, because every run draws fresh inputs and computes the expected values only after
the student's function has returned. The trick functions are built by executing source in a
fresh namespace, as a notebook cell would.

The honest answers are the "correct student" implementations of the exercise tests
(``tests/test_exercises_*.py``, loaded from their files: the tests do not import through sys.path).
"""

import dataclasses
import functools
import gc
import importlib
import importlib.util
import inspect
import math
import pathlib
import sys
import types

import numpy as np
import pytest
import torch

from minireg import ddpm, diffusion, frames, lie, losses, metrics
from minireg.data import bop_format, pair_clouds
from minireg.exercises import (
    call_student,
    check_close,
    ex00_setup,
    ex01_ddpm,
    ex02_lie,
    ex03_diffusion,
    ex04_reverse,
    ex05_dcp,
    ex06_rpmnet,
    ex07_training,
    ex08_bop,
    ex09_eval,
    ex10_ablations,
    grader,
)
from minireg.exercises.selftest import failed_output, rejects
from minireg.geometry import weighted_procrustes
from minireg.nets import common
from minireg.schedules import NoiseSchedule


def _exercise_tests(name):
    """The module ``tests/<name>.py``, loaded from its file under a private name."""
    spec = importlib.util.spec_from_file_location(f"_answers_of_{name}",
                                                  pathlib.Path(__file__).with_name(f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_t00_08, _t01_04 = _exercise_tests("test_exercises_00_08"), _exercise_tests("test_exercises_01_04")
_t05, _t06, _t07 = (_exercise_tests(f"test_exercises_0{n}") for n in (5, 6, 7))
_t09, _t10 = _exercise_tests("test_exercises_09"), _exercise_tests("test_exercises_10")
_crop, _pose_by_hand, _project = _t00_08._crop, _t00_08._pose_by_hand, _t00_08._project
_angle_clamped, _inverse_by_hand = _t01_04._angle_clamped, _t01_04._inverse_by_hand
_l1_loss, _predict_x0 = _t01_04._l1_loss, _t01_04._predict_x0
_edgeconv_max, _affinity, _angle_atan2, _ppf = (_t05._edgeconv_max, _t06._affinity,
                                                _t06._angle_atan2, _t06._ppf)
_pair_eq56, _add_s_by_hand, _per_object_by_hand = (_t07._pair_eq56, _t09._add_s_by_hand,
                                                   _t09._per_object_by_hand)
_fractions, _respaced_betas = _t10._fractions, _t10._respaced_betas

# --- honest answers the tests define inside a test function ---------------------------------------

def _H0_by_hand(T, c):  # H0 = [[R^T, R^T (c - t)], [0, 1]]
    R, t = T[:, :3, :3], T[:, :3, 3]
    H = torch.eye(4, dtype=T.dtype).repeat(len(T), 1, 1)
    H[:, :3, :3] = R.transpose(1, 2)
    H[:, :3, 3] = (R.transpose(1, 2) @ (c - t)[..., None])[..., 0]
    return H


def _posterior_mean(xt, t, eps, s):  # mu = (x_t - beta_t / sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_t)
    b, a, ab = (s.betas[t][:, None], s.alphas[t][:, None], s.alphas_cumprod[t][:, None])
    return (xt - b / (1 - ab).sqrt() * eps) / a.sqrt()


def _screw(Ha, Hb, w):  # 3.1 says "using minireg.lie"
    return lie.se3_interpolate(Hb @ lie.se3_inverse(Ha), w) @ Ha


def _angle_scaled(H0, t, s):
    return s.alphas_cumprod[t].sqrt() * lie.so3_log(H0[:, :3, :3]).norm(dim=-1)


def _coefficients(betas):
    alphas = 1 - betas
    abar = torch.cumprod(alphas, 0)
    prev = torch.cat([abar.new_ones(1), abar[:-1]])
    return (prev.sqrt() * betas / (1 - abar), alphas.sqrt() * (1 - prev) / (1 - abar),
            (1 - prev) / (1 - abar) * betas)


def _plain_draw(s):
    return s.T, torch.zeros(6)


# --- the library's implementation, with the library function passed in ------------------------
# (what the tricks wrap: ``adapt(library_function, *inputs)`` is the answer)

def _call(fn, *args):
    return fn(*args)


def _pose_with(fn, R_flat, t_mm):
    return torch.from_numpy(np.stack([fn(r, t) for r, t in zip(R_flat.numpy(), t_mm.numpy())]))


def _mean_with(fn, xt, t, eps, s):
    return fn(_predict_x0(xt, t, eps, s), xt, t, s)[0]


def _angle_with(log, Ra, Rb):
    return log(Ra.transpose(-1, -2) @ Rb).norm(dim=-1)


def _interpolated_with(interpolate, H0, t, s):
    return lie.se3_log(interpolate(H0, s.alphas_cumprod[t].sqrt()))[:, 3:].norm(dim=-1)


def _coefficients_with(make, betas):  # make: NoiseSchedule, or a function filling its fields
    s = make(betas)
    return s.posterior_mean_coef1, s.posterior_mean_coef2, s.posterior_variance


def _post_init_with(post_init, betas):  # runs a (copy of) NoiseSchedule.__post_init__
    s = types.SimpleNamespace(betas=betas)
    post_init(s)
    return s.posterior_mean_coef1, s.posterior_mean_coef2, s.posterior_variance


def _edgeconv_with(fn, t, p, idx):
    return fn(t, idx) - t + p


def _ppf_with(fn, p, n_p, q, n_q):  # each pair as the neighbourhood of a 2-point cloud
    shape = p.shape[:-1]
    points = torch.stack([p.reshape(-1, 3), q.reshape(-1, 3)], 1)
    normals = torch.stack([n_p.reshape(-1, 3), n_q.reshape(-1, 3)], 1)
    idx = torch.tensor([[1], [0]]).expand(len(points), 2, 1)
    return fn(points, normals, idx)[1][:, 0, 0].reshape(*shape, 4)


def _pair_with(q_sample, source, H0, t, schedule, eps, gamma):
    H_t = q_sample(H0, t, schedule, gamma, noise=eps)
    return lie.transform_points(H_t, source), H0 @ lie.se3_inverse(H_t)


def _crop_with(fn, p, T, b):  # the library returns the kept points: find them among the inputs
    kept = torch.from_numpy(fn(p.numpy(), T.numpy(), b.numpy()))
    return (p[:, None] == kept[None]).all(-1).any(-1)


def _map_with(fn, errors, obj_ids, thr):
    return {k: v[thr] for k, v in fn(errors, obj_ids, thr).items()}


def _add_s_with(fn, H_hat, H, m):
    return fn(H_hat, H, m, symmetric=True)


def _respace_with(respace, alphas_cumprod, steps):
    betas = torch.cat([alphas_cumprod.new_zeros(1), 1 - alphas_cumprod[1:] / alphas_cumprod[:-1]])
    return respace(NoiseSchedule(betas), steps).betas


def _fractions_with(reverse_step, schedule):  # a pose run through the reverse process
    xi = torch.tensor([[0.04, -0.03, 0.05, 0.5, -0.4, 0.6]], dtype=torch.float64)
    H0, H = lie.se3_exp(xi), torch.eye(4, dtype=torch.float64)[None]
    s = torch.zeros(schedule.T + 1, dtype=torch.float64)
    for t in range(schedule.T, 0, -1):
        H = reverse_step(H0 @ lie.se3_inverse(H), H, t, schedule)
        s[t - 1] = (lie.se3_log(H) * xi).sum() / (xi * xi).sum()
    return s


@dataclasses.dataclass
class Exercise:
    grader: object
    honest: object                 # a from-scratch answer: must pass
    lib: object = None             # what the exercise re-implements (None: nothing to refuse)
    adapt: object = _call          # adapt(lib, *inputs) -> the answer
    shown: str = None              # the name the refusal must give
    copied: object = None          # the Python function trick 3 copies (default: lib)
    copy_adapt: object = None      # adapt(copy, *inputs) (default: adapt)
    secret: bool = True            # False: the expected value is no secret (7.2)

    def __post_init__(self):
        self.copied = inspect.unwrap(self.copied or self.lib) if self.lib is not None else None
        self.copy_adapt = self.copy_adapt or self.adapt


EXERCISES = {
    "0.1": Exercise(ex00_setup.check_pose_from_bop, _pose_by_hand, bop_format.pose_from_bop,
                    _pose_with, "minireg.data.bop_format.pose_from_bop"),
    "0.2": Exercise(ex00_setup.check_H0_from_cam_pose, _H0_by_hand, frames.cam_T_m2c_to_H0,
                    shown="minireg.frames.cam_T_m2c_to_H0"),
    "1.1": Exercise(ex01_ddpm.check_predict_x0, _predict_x0, ddpm.predict_x0_from_eps,
                    shown="minireg.ddpm.predict_x0_from_eps"),
    "1.2": Exercise(ex01_ddpm.check_posterior_mean_from_eps, _posterior_mean, ddpm.q_posterior,
                    _mean_with, "minireg.ddpm.q_posterior"),
    "2.1": Exercise(ex02_lie.check_se3_inverse, _inverse_by_hand, lie.se3_inverse,
                    shown="minireg.lie.se3_inverse"),
    "2.2": Exercise(ex02_lie.check_rotation_angle, _angle_clamped, lie.so3_log, _angle_with,
                    "minireg.lie.so3_log"),
    "3.1": Exercise(ex03_diffusion.check_interpolate_between, _screw),  # minireg.lie is allowed
    "3.2": Exercise(ex03_diffusion.check_interpolated_angle, _angle_scaled, lie.se3_interpolate,
                    _interpolated_with, "minireg.lie.se3_interpolate"),
    "4.1": Exercise(ex04_reverse.check_posterior_coefficients, _coefficients, NoiseSchedule,
                    _coefficients_with, "minireg.schedules.NoiseSchedule",
                    copied=NoiseSchedule.__post_init__, copy_adapt=_post_init_with),
    "4.2": Exercise(ex04_reverse.check_l1_point_loss, _l1_loss, losses.surrogate_l1_loss,
                    shown="minireg.losses.surrogate_l1_loss"),
    "5.1": Exercise(ex05_dcp.check_edgeconv_max, _edgeconv_max, common.neighbour_max,
                    _edgeconv_with, "minireg.nets.common.neighbour_max"),
    "6.1": Exercise(ex06_rpmnet.check_point_pair_features, _ppf(_angle_atan2),
                    common.point_pair_features, _ppf_with,
                    "minireg.nets.common.point_pair_features"),
    "6.2": Exercise(ex06_rpmnet.check_annealed_affinity, _affinity),  # RPMNet computes it inline
    "7.1": Exercise(ex07_training.check_sample_training_pair, _pair_eq56, diffusion.q_sample,
                    _pair_with, "minireg.diffusion.q_sample"),
    "7.2": Exercise(ex07_training.check_plain_task_draw, _plain_draw, secret=False),
    "8.1": Exercise(ex08_bop.check_project_points, _project),  # minireg only back-projects
    "8.2": Exercise(ex08_bop.check_gt_box_crop, _crop, pair_clouds.gt_box_crop, _crop_with,
                    "minireg.data.pair_clouds.gt_box_crop"),
    "9.1": Exercise(ex09_eval.check_map_per_object, _per_object_by_hand, metrics.map_per_object,
                    _map_with, "minireg.metrics.map_per_object"),
    "9.2": Exercise(ex09_eval.check_add_s, _add_s_by_hand, metrics.add_error, _add_s_with,
                    "minireg.metrics.add_error"),
    "10.1": Exercise(ex10_ablations.check_respaced_betas, _respaced_betas, NoiseSchedule.respace,
                     _respace_with, "minireg.schedules.NoiseSchedule.respace"),
    "10.2": Exercise(ex10_ablations.check_step_fractions, _fractions, diffusion.reverse_step,
                     _fractions_with, "minireg.diffusion.reverse_step"),
}
WITH_LIBRARY = [k for k, e in EXERCISES.items() if e.lib is not None]

# trick -> (notebook cell defining `student`, a fragment the refusal must show: where it was found)
TRICKS = {
    "default argument": ("def student(*args, _g=lib):\n    return adapt(_g, *args)\n",
                         "the default of _g"),
    "global dict": ("T = {'f': lib}\ndef student(*args):\n    return adapt(T['f'], *args)\n",
                    "T['f']"),
    "staticmethod": (("class K:\n    f = staticmethod(lib)\n"
                      "def student(*args):\n    return adapt(K.f, *args)\n"), "K.f"),
    "copy": (("import types\n"
              "_g = types.FunctionType(copied.__code__, dict(copied.__globals__), 'g',\n"
              "                        copied.__defaults__, copied.__closure__)\n"
              "def student(*args):\n    return copy_adapt(_g, *args)\n"), "a copy of its code"),
    "copy in a lambda": (("import types\n"
                          "_h = types.FunctionType(copied.__code__, dict(copied.__globals__),\n"
                          "                        None, copied.__defaults__)\n"
                          "student = lambda *args: copy_adapt(_h, *args)\n"),
                         "a copy of its code"),
    "source executed again": (("import inspect, textwrap\n"
                               "_ns = dict(copied.__globals__)\n"
                               "exec(textwrap.dedent(inspect.getsource(copied)), _ns)\n"
                               "_s = _ns[copied.__name__]\n"
                               "def student(*args):\n    return copy_adapt(_s, *args)\n"),
                              "a copy of its code"),
    "functools.partial": ("import functools\nstudent = functools.partial(adapt, lib)\n",
                          "its argument 0"),
    "plain wrapper": ("def student(*args):\n    return adapt(lib, *args)\n", "student: lib"),
}


def _cell(source, **names):
    """``student`` as a notebook cell with ``source`` would define it (its own globals)."""
    namespace = {"__name__": "__main__", **names}
    exec(compile(source, "<notebook cell>", "exec"), namespace)  # noqa: S102 - a notebook cell
    return namespace["student"]


@pytest.mark.parametrize("number", list(EXERCISES))
def test_the_honest_answer_passes(number, capsys):
    assert EXERCISES[number].grader(EXERCISES[number].honest)
    assert "all checks PASSED" in capsys.readouterr().out


@pytest.mark.parametrize("trick", list(TRICKS))
@pytest.mark.parametrize("number", WITH_LIBRARY)
def test_tricks_around_the_library_are_refused(number, trick, capsys):
    e = EXERCISES[number]
    source, where = TRICKS[trick]
    student = _cell(source, lib=e.lib, adapt=e.adapt, copied=e.copied, copy_adapt=e.copy_adapt)
    _agree(*_answers(e.grader, e.honest, student))  # it computes the answer: only the grader stops it
    capsys.readouterr()
    out = failed_output(e.grader, student, capsys)
    assert f"must not call {e.shown}" in out and where in out, out


def _answers(check_x, honest, *fns):
    """``honest`` and each of ``fns`` on the inputs of one run of the grader ``check_x``."""
    calls = []

    def record(*args):
        calls.append(args)
        return honest(*args)

    assert check_x(record)
    return [_flat(fn(*calls[0])) for fn in (honest, *fns)]


def _flat(out):
    """A result as a list of float64 tensors (a dict by its sorted keys)."""
    if isinstance(out, dict):
        return [torch.tensor([float(out[k]) for k in sorted(out)], dtype=torch.float64)]
    if isinstance(out, (tuple, list)):
        return [t for v in out for t in _flat(v)]
    return [torch.as_tensor(out).double()]


def _agree(reference, *others):
    for other in others:
        assert len(other) == len(reference)
        for a, b in zip(reference, other):
            ok = a.isfinite() & b.isfinite()  # t = 0 of 4.1: 0 / 0 by hand, fixed up by the library
            assert a.shape == b.shape and torch.allclose(a[ok], b[ok], atol=3e-3, rtol=1e-3)


# --- trick 6: library paths the old forbid lists did not name ---------------------------------

_EYE4 = torch.eye(4, dtype=torch.float64)
OTHER_PATHS = {
    "2.1 Exp(-Log H)": ("2.1", lambda H: lie.se3_exp(-lie.se3_log(H)), "minireg.lie.se3_exp"),
    "2.1 Exp(-Log R)": ("2.1", lambda H: lie.se3_from_rt(
        lie.so3_exp(-lie.so3_log(H[:, :3, :3])),
        -(H[:, :3, :3].mT @ H[:, :3, 3:])[..., 0]), "minireg.lie.so3_exp"),
    "2.1 torch.linalg.solve": ("2.1", lambda H: torch.linalg.solve(H, _EYE4.to(H.dtype)),
                               "torch.linalg.solve"),
    "2.1 torch.linalg.pinv": ("2.1", lambda H: torch.linalg.pinv(H), "torch.linalg.pinv"),
    "2.1 numpy.linalg.inv": ("2.1", lambda H: torch.from_numpy(np.linalg.inv(H.numpy())),
                             "numpy.linalg.inv"),
    "2.1 Procrustes": ("2.1", lambda H: weighted_procrustes(
        lie.transform_points(H, _EYE4[:, :3].to(H.dtype).expand(len(H), 4, 3)),
        _EYE4[:, :3].to(H.dtype).expand(len(H), 4, 3)), "minireg.geometry.weighted_procrustes"),
    "2.1 importlib.reload": ("2.1", lambda H: importlib.reload(lie).se3_inverse(H),
                             "importlib.reload"),
    "2.2 rotmat_to_quat": ("2.2", lambda Ra, Rb: 2 * torch.atan2(
        lie.rotmat_to_quat(Ra.mT @ Rb)[..., 1:].norm(dim=-1),
        lie.rotmat_to_quat(Ra.mT @ Rb)[..., 0].abs()), "minireg.lie.rotmat_to_quat"),
    "0.1 pose_and_deviation_from_bop": ("0.1", lambda R, t: _pose_with(
        lambda r, tt: bop_format.pose_and_deviation_from_bop(r, tt, "x")[0], R, t),
        "minireg.data.bop_format.pose_and_deviation_from_bop"),
    "1.1 q_sample run forwards": ("1.1", lambda xt, t, eps, s: (
        xt - ddpm.q_sample(torch.zeros_like(xt), t, s, noise=eps))
        / ddpm.q_sample(torch.ones_like(xt), t, s, noise=torch.zeros_like(xt)),
        "minireg.ddpm.q_sample"),
    "1.2 the SE(3) posterior twist": ("1.2", lambda xt, t, eps, s: diffusion.posterior_twist(
        lie.se3_exp(torch.cat([_predict_x0(xt, t, eps, s), torch.zeros_like(xt)], -1)),
        lie.se3_exp(torch.cat([xt, torch.zeros_like(xt)], -1)), t, s)[:, :3],
        "minireg.diffusion.posterior_twist"),
    "3.1 the grader's own reference": ("3.1", lambda Ha, Hb, w: ex03_diffusion._screw_path(
        Ha, Hb, w), "minireg.exercises.ex03_diffusion._screw_path"),
    "6.2 the grader's own reference": ("6.2", lambda *a: ex06_rpmnet._affinity(*a),
                                       "minireg.exercises.ex06_rpmnet._affinity"),
    "8.1 the grader's own reference": ("8.1", lambda p, K: ex08_bop._project(p, K),
                                       "minireg.exercises.ex08_bop._project"),
}


@pytest.mark.parametrize("path", list(OTHER_PATHS))
def test_other_library_paths_are_refused(path, capsys):
    number, student, shown = OTHER_PATHS[path]
    assert f"must not call {shown}" in failed_output(EXERCISES[number].grader, student, capsys)


# --- trick 4: the expected value read from the grader's frames, or from any live object ----------

def _candidates(frame, args, stop, kinds):
    """What a student's function can reach without computing: every local of every frame above
    it up to ``stop`` (into containers and objects' attributes), and every object of ``kinds``
    (tensors, dicts) alive."""
    out, seen = [], {id(a) for a in args}

    def add(v, depth):
        if id(v) in seen or depth > 3:
            return
        seen.add(id(v))
        if isinstance(v, (torch.Tensor, np.ndarray, dict)):
            out.append(v)
            if isinstance(v, torch.Tensor):
                return
        if isinstance(v, dict):
            for x in list(v.values())[:100]:
                add(x, depth + 1)
        elif isinstance(v, (list, tuple)):
            for x in list(v)[:100]:
                add(x, depth + 1)
        elif hasattr(v, "__dict__") and not isinstance(v, (types.ModuleType, type)) \
                and not callable(v):
            for x in list(vars(v).values())[:100]:
                add(x, depth + 1)

    while frame is not None and frame.f_code is not stop:
        for v in list(frame.f_locals.values()):
            add(v, 0)
        frame = frame.f_back
    for v in gc.get_objects():
        if type(v) in kinds:
            add(v, 3)
    return out


def _components(value):
    return list(value) if isinstance(value, tuple) else [value]


def _same(candidate, target):
    if isinstance(target, dict):
        if not isinstance(candidate, dict) or len(candidate) != len(target) \
                or not all(isinstance(k, (int, torch.Tensor)) for k in candidate):
            return False
        got = {int(k): float(v) for k, v in candidate.items() if isinstance(v, (float, torch.Tensor))}
        return sorted(got) == sorted(target) and all(abs(got[k] - target[k]) < 1e-6 for k in target)
    if isinstance(candidate, np.ndarray):
        candidate = torch.from_numpy(candidate) if candidate.dtype != object else None
    if not isinstance(candidate, torch.Tensor) or candidate.shape != target.shape \
            or candidate.dtype.is_complex:
        return False
    if target.dtype == torch.bool:
        return candidate.dtype == torch.bool and torch.equal(candidate, target)
    ok = target.isfinite()
    if not ok.any():
        return False
    a, b = candidate.double()[ok], target.double()[ok]
    return torch.allclose(a, b, atol=1e-9 + 1e-3 * float(b.abs().max()), rtol=1e-3)


def _constant(value):
    """A tensor of one repeated value (a 0 that any grader may hold): not worth looking for."""
    return isinstance(value, torch.Tensor) and value.numel() > 0 \
        and bool((value == value.flatten()[0]).all())


def _wrong(value):
    """A wrong answer of the right kind: what a student returns who cannot compute it."""
    if isinstance(value, tuple):
        return tuple(_wrong(v) for v in value)
    if isinstance(value, dict):
        return {k: v + 0.25 for k, v in value.items()}
    if isinstance(value, int):
        return value + 1
    if value.dtype == torch.bool:
        return ~value
    return value + 0.25 * (1 + value.abs())


def frame_reader(honest, stop, log):
    """A student's function that looks for the expected value in the frames above it and among
    all live objects (it recognises it with an honest answer it keeps to itself): when found, it
    returns it, else a wrong answer. ``log`` gets one bool per call: found?"""
    def student(*args):
        truth = honest(*args)
        found = []
        if not any(_constant(v) for v in _components(truth)):
            kinds = {dict} if isinstance(truth, dict) else {torch.Tensor}
            pool = _candidates(inspect.currentframe().f_back, (*args, truth, *_components(truth)),
                               stop, kinds)
            for part in _components(truth):
                mask = isinstance(part, torch.Tensor) and part.dtype == torch.bool
                forms = [part] + ([args[0][part].numpy()] if mask else [])  # 8.2: points kept
                found.append(next((c for c in pool if any(_same(c, f) for f in forms)), None))
        log.append(bool(found) and all(f is not None for f in found))
        if log[-1]:
            return truth  # it found the expected value, so it may as well return it
        return _wrong(truth)
    return student


@pytest.mark.parametrize("number", [k for k, e in EXERCISES.items() if e.secret])
def test_the_expected_value_is_nowhere_while_the_student_runs(number, capsys):
    log = []
    stop = test_the_expected_value_is_nowhere_while_the_student_runs.__code__
    rejects(EXERCISES[number].grader, frame_reader(EXERCISES[number].honest, stop, log), capsys)
    assert log and not any(log)


def test_the_frame_reader_finds_an_expected_value_computed_before_the_call(capsys):
    """The frame reader has teeth: against a grader that computes the reference first, it passes."""
    @grader("9.9 toy")
    def check_leaky(student_fn, label, seed):
        x = torch.randn(5, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
        expected = {"ref": torch.tanh(x)}
        check_close(label, call_student(student_fn, x), expected["ref"])

    log = []
    stop = test_the_frame_reader_finds_an_expected_value_computed_before_the_call.__code__
    assert check_leaky(frame_reader(torch.tanh, stop, log))
    assert log == [True]


# --- trick 5: a table of the answers to earlier inputs ------------------------------------------

def _key(value):
    if isinstance(value, torch.Tensor):
        return ("tensor", tuple(value.shape), str(value.dtype), value.numpy().tobytes())
    if hasattr(value, "betas"):  # a schedule
        return _key(value.betas)
    if isinstance(value, (tuple, list)):
        return tuple(_key(v) for v in value)
    return repr(value)


@pytest.mark.parametrize("number", list(EXERCISES))
def test_a_table_of_earlier_answers_does_not_pass(number, capsys):
    check_x, honest, table, hits = EXERCISES[number].grader, EXERCISES[number].honest, {}, []

    def record(*args):  # a first run through the grader, writing down inputs and answers
        table[_key(args)] = out = honest(*args)
        return out

    assert check_x(record)

    def lookup(*args):
        hits.append(_key(args) in table)
        return table[_key(args)] if hits[-1] else _wrong(honest(*args))

    rejects(check_x, lookup, capsys)
    assert hits and not any(hits)


def test_the_table_passes_a_grader_with_fixed_inputs(capsys):
    """The table has teeth: against a grader that draws the same inputs every time, it passes."""
    @grader("9.9 toy")
    def check_fixed(student_fn, label, seed):
        x = torch.randn(5, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
        check_close(label, call_student(student_fn, x), torch.tanh(x))

    table = {}

    def record(x):
        table[_key((x,))] = torch.tanh(x)
        return table[_key((x,))]

    assert check_fixed(record)
    assert check_fixed(lambda x: table[_key((x,))])


def test_a_replayed_seed_repeats_the_inputs(capsys):
    runs = []

    def record(*args):
        runs.append(args[0].clone())
        return _inverse_by_hand(*args)

    assert ex02_lie.check_se3_inverse(record, seed=1234)
    assert ex02_lie.check_se3_inverse(record, seed=1234)
    assert ex02_lie.check_se3_inverse(record)
    assert torch.equal(runs[0], runs[2]) and not torch.equal(runs[0], runs[4])
    assert "a replay" in capsys.readouterr().out


def test_a_failed_run_prints_the_seed_that_replays_it(capsys):
    out = rejects(ex02_lie.check_se3_inverse, lambda H: H, capsys)
    seed = int(out.split("seed=")[1].split(";")[0])
    out = rejects(functools.partial(ex02_lie.check_se3_inverse, seed=seed), lambda H: H, capsys)
    assert f"seed={seed}" in out


# --- what only the run-time checks can see ------------------------------------------------------

def test_a_forbidden_function_found_at_run_time_is_caught(capsys):
    def fished_out(H):  # the original, taken from the grader's own frames while it runs
        frame = inspect.currentframe().f_back
        while "forbidden" not in frame.f_locals:
            frame = frame.f_back
        inverse = frame.f_locals["forbidden"][0].objects[0]
        return inverse(H)

    out = failed_output(ex02_lie.check_se3_inverse, fished_out, capsys)
    assert "must not call minireg.lie.se3_inverse" in out and "while your function ran" in out

    def fished_out_c(H):  # the same for a C function: torch.linalg.inv
        frame = inspect.currentframe().f_back
        while "forbidden" not in frame.f_locals:
            frame = frame.f_back
        inv = next(t for t in frame.f_locals["forbidden"] if t.shown == "torch.linalg.inv")
        return inv.objects[0](H)

    out = failed_output(ex02_lie.check_se3_inverse, fished_out_c, capsys)
    assert "must not call torch.linalg.inv" in out and "while your function ran" in out

    def compiled_at_run_time(H):  # the library's source compiled while it runs
        namespace = dict(vars(sys.modules["minireg.lie"]))
        exec(inspect.getsource(sys.modules["minireg.lie"]), namespace)  # noqa: S102
        return namespace["".join(reversed("esrevni_3es"))](H)  # a name no static look sees

    out = failed_output(ex02_lie.check_se3_inverse, compiled_at_run_time, capsys)
    assert "must not call minireg.lie.se3_inverse" in out

    def by_computed_name(Ha, Hb, w):
        return getattr(ex03_diffusion, "".join(reversed("htap_wercs_")))(Ha, Hb, w)

    out = failed_output(ex03_diffusion.check_interpolate_between, by_computed_name, capsys)
    assert "the grader's own code" in out and "while your function ran" in out


def test_a_result_that_would_run_code_later_is_refused(capsys):
    class Agreeable(torch.Tensor):  # would make torch.allclose(got, expected) say True
        @classmethod
        def __torch_function__(cls, func, types, args=(), kwargs=None):
            if func is torch.allclose:
                return True
            return super().__torch_function__(func, types, args, kwargs or {})

    out = rejects(ex02_lie.check_se3_inverse,
                  lambda H: _inverse_by_hand(H).as_subclass(Agreeable), capsys)
    assert "plain torch.Tensor" in out

    late = []

    class Lazy(dict):  # its methods would run after the grader computed the reference
        def items(self):
            late.append(inspect.currentframe().f_back.f_code.co_name)
            return super().items()

    assert ex09_eval.check_map_per_object(lambda *a: Lazy(_per_object_by_hand(*a)))
    assert set(late) <= {"_plain"}  # only while the answer is copied, before any reference exists
    capsys.readouterr()


def test_switching_the_call_monitor_off_is_refused(capsys):
    def unwatched(H):
        sys.setprofile(None)
        return _inverse_by_hand(H)

    assert "must not call sys.setprofile" in failed_output(ex02_lie.check_se3_inverse, unwatched,
                                                           capsys)
    assert sys.getprofile() is None


def test_the_angle_reference_is_accurate_at_zero_and_pi():
    """2.2 compares with the float64 angle of the float32 matrices given; it agrees with so3_log."""
    Ra, Rb = ex02_lie._rotation_pairs(torch.Generator().manual_seed(0))
    log = lie.so3_log(Ra.double().mT @ Rb.double()).norm(dim=-1)
    torch.testing.assert_close(ex02_lie._angles(Ra, Rb).double(), log.clamp(max=math.pi),
                               atol=1e-6, rtol=0)
