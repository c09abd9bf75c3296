"""Tests for minireg.methods: the RegistrationMethod protocol, its implementations, the harness."""

import subprocess
import sys

import pytest
import torch

from minireg import baselines
from minireg.baselines import ClassicalMethod, classical_methods
from minireg.evaluate import evaluate
from minireg.inference import Registrar
from minireg.lie import se3_inverse, transform_points
from minireg.lie_sampling import random_se3
from minireg.methods import RegistrationMethod
from minireg.nets import build_surrogate

TINY_DCP = {"k": 8, "edge_channels": [16, 16], "emb_dims": 16, "heads": 2, "ff_dims": 32}

pytestmark = pytest.mark.usefixtures("one_thread")


def samples(n=2, seed=0):
    """Pairs whose source is the first 40 model points moved by H0^-1 (metres, ~5 cm objects)."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for i in range(n):
        model = 0.05 * torch.randn(64, 3, generator=g)
        H0 = random_se3(1, 0.02, generator=g)[0]
        out.append({"source": transform_points(se3_inverse(H0), model[:40]), "model": model,
                    "H0": H0, "source_centroid": torch.tensor([0.0, 0.0, 0.7]), "obj_id": 1,
                    "scene_id": 1, "im_id": i, "visib_fract": 1.0})
    return out


def registrar():
    torch.manual_seed(0)
    return Registrar(build_surrogate("dcp", **TINY_DCP).eval(), steps=2)


def test_the_module_loads_no_network_torch_or_open3d():
    code = ("import sys, minireg.methods; "
            "print(sorted(m for m in ('torch', 'open3d', 'minireg.nets') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_classical_methods_and_registrars_are_registration_methods():
    assert issubclass(ClassicalMethod, RegistrationMethod)
    assert issubclass(Registrar, RegistrationMethod)
    assert isinstance(ClassicalMethod("ICP", None, "point"), RegistrationMethod)  # no Open3D needed
    assert isinstance(registrar(), RegistrationMethod)
    if baselines.open3d_available():
        assert all(isinstance(m, RegistrationMethod) for m in classical_methods().values())
    assert isinstance(lambda source, model: torch.eye(4), RegistrationMethod)  # plain functions too
    for not_a_method in ("diff-dcp", None, 3, torch.eye(4), {"ICP": None}):
        assert not isinstance(not_a_method, RegistrationMethod)


def test_the_protocol_changes_no_dataclass_behaviour():
    a, b = ClassicalMethod("ICP", None, "point"), ClassicalMethod("ICP", None, "point")
    assert a == b and hash(a) == hash(b) and a.name == "ICP"
    assert not getattr(a, "batched", False) and registrar().batched  # harness timing unchanged
    with pytest.raises(AttributeError):
        a.name = "FGR"  # still frozen


def test_evaluate_runs_a_registrar_as_when_called_directly():
    pairs = samples()
    direct = registrar()
    expected = [direct(s["source"], s["model"]) for s in pairs]
    res = evaluate({"Diff-DCP": registrar()}, pairs, progress=False, warmup=0)
    for H, pose in zip(expected, res.poses["Diff-DCP"], strict=True):
        assert torch.equal(H.double().reshape(-1), torch.tensor(pose, dtype=torch.float64))


class Counting:
    """A method that counts its calls (identity pose)."""

    def __init__(self):
        self.calls = 0

    def __call__(self, source, model):
        self.calls += 1
        return torch.eye(4)


def test_a_method_that_is_not_callable_is_named_before_anything_runs():
    first = Counting()
    with pytest.raises(TypeError, match="method 'Diff-DCP' is a str, not a registration method"):
        evaluate({"ICP": first, "Diff-DCP": "diff-dcp"}, samples(1), progress=False)
    with pytest.raises(TypeError, match="method 'RANSAC' is a NoneType"):
        evaluate({"RANSAC": None}, samples(1), progress=False)
    with pytest.raises(TypeError, match="method 'ICP' is the class ClassicalMethod; pass an"):
        evaluate({"ICP": ClassicalMethod}, samples(1), progress=False)
    assert first.calls == 0  # checked before the first method ran


def test_methods_must_be_a_dict_of_named_methods():
    for bad in ([Counting()], Counting(), "ICP"):
        with pytest.raises(TypeError, match=r"'methods' must be a dict \{name: method\}, got"):
            evaluate(bad, samples(1), progress=False)
    res = evaluate({}, samples(1), progress=False)  # no methods (e.g. Open3D missing): empty
    assert res.methods == [] and len(res.instances) == 1
