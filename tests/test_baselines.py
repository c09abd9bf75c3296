"""Tests for minireg.baselines: real Open3D registrations on a clean partial view of a toy object."""

import math

import pytest
import torch
import trimesh

from minireg import baselines
from minireg.baseline_tuning import tune_baselines
from minireg.baselines import BaselineConfig, ClassicalMethod, classical_methods
from minireg.lie import se3_exp, se3_inverse, transform_points
from minireg.metrics import rotation_error_deg, translation_error_cm

pytestmark = pytest.mark.skipif(not baselines.open3d_available(), reason="Open3D not installed")


def toy_mesh():
    """An asymmetric ~15 cm object: a bar, a stem off-centre and a knob (metres)."""
    parts = [trimesh.creation.box((0.14, 0.03, 0.03)), trimesh.creation.box((0.03, 0.09, 0.03)),
             trimesh.creation.cylinder(radius=0.015, height=0.03)]
    parts[1].apply_translation((0.03, -0.06, 0.0))
    parts[2].apply_translation((-0.05, 0.0, 0.03))
    return trimesh.util.concatenate(parts)


@pytest.fixture(scope="module")
def pair():
    """Model cloud, a clean partial view of it (faces turned to a camera on -z) and H0 (5 deg, 1 cm)."""
    mesh = toy_mesh()
    model, _ = trimesh.sample.sample_surface(mesh, 1024, seed=0)
    pts, faces = trimesh.sample.sample_surface(mesh, 6000, seed=1)
    axis = torch.nn.functional.normalize(torch.tensor([1.0, 2.0, 0.5], dtype=torch.float64), dim=0)
    xi = torch.cat([torch.tensor([0.006, -0.008, 0.0], dtype=torch.float64), math.radians(5) * axis])
    H0 = se3_exp(xi)  # 5 deg, 1 cm
    src = transform_points(se3_inverse(H0), torch.as_tensor(pts))
    normals = torch.as_tensor(mesh.face_normals[faces]) @ H0[:3, :3]  # R0^T n, row form
    visible = (normals[:, 2] < 0).nonzero().squeeze(1)
    keep = visible[torch.randperm(len(visible), generator=torch.Generator().manual_seed(0))[:512]]
    return src[keep].float(), torch.as_tensor(model).float(), H0.float()


def errors(H, H0):
    return (rotation_error_deg(H, H0).item(),
            translation_error_cm(H[:3, 3], H0[:3, 3]).item())


@pytest.mark.parametrize("name", ["ICP", "ICP (point-to-plane)", "FGR + ICP", "RANSAC + ICP"])
def test_recovers_small_transform_from_partial_view(pair, name):
    source, model, H0 = pair
    H = classical_methods()[name](source, model)
    assert H.dtype == torch.float32 and H.shape == (4, 4)
    re, te = errors(H, H0)
    assert re < 1.0 and te < 0.2, f"{name}: RE {re:.2f} deg, TE {te:.2f} cm"


@pytest.mark.parametrize("name, max_deg", [("FGR", 2.0), ("RANSAC", 2.0), ("RANSAC + ICP", 1.0)])
def test_global_methods_on_full_clean_cloud(pair, name, max_deg):
    """Source = the model's own points moved by H0^-1: every FPFH feature has its exact match.
    The global estimates alone end about 1 deg off (1 cm gate, 4 mm voxels); ICP then refines.
    (On the 512-point partial view FGR alone does not converge: it needs many correct mutual
    feature matches, which sparse views do not give; the paper's FGR row is near zero too.)"""
    _, model, H0 = pair
    source = transform_points(se3_inverse(H0), model)
    re, te = errors(classical_methods()[name](source, model), H0)
    assert re < max_deg and te < 0.2, f"{name}: RE {re:.2f} deg, TE {te:.2f} cm"


def test_ransac_from_a_large_rotation(pair):
    """RANSAC on FPFH does not need a close start: rotate the view 120 deg first."""
    source, model, H0 = pair
    turn = se3_exp(torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, math.radians(120)]))
    H = classical_methods()["RANSAC + ICP"](transform_points(turn, source), model)
    re, te = errors(H @ turn, H0)
    assert re < 1.0 and te < 0.2, f"RE {re:.2f} deg, TE {te:.2f} cm"


def test_interface(pair):
    source, model, _ = pair
    methods = classical_methods()
    assert list(methods) == ["ICP", "ICP (point-to-plane)", "FGR", "FGR + ICP", "RANSAC",
                             "RANSAC + ICP"]
    icp = methods["ICP"]
    assert isinstance(icp, ClassicalMethod) and icp.config == BaselineConfig()
    batch = icp(torch.stack([source, source]), torch.stack([model, model]))  # looped
    assert batch.shape == (2, 4, 4)
    torch.testing.assert_close(batch[0], icp(source, model))
    torch.testing.assert_close(batch[1, 3], torch.tensor([0.0, 0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match="'source'"):
        icp(source[:, :2], model)
    bad = source.clone()
    bad[0, 0] = math.nan
    with pytest.raises(ValueError, match="non-finite"):
        icp(bad, model)


def test_model_cloud_is_prepared_once_per_object(pair, monkeypatch):
    """The model's cloud, normals and FPFH are kept between calls; the poses do not change (RANSAC
    is left out of that comparison: its threads can pick another winner, docs/metrics.md)."""
    source, model, _ = pair
    repeatable = [name for name in classical_methods() if not name.startswith("RANSAC")]
    fresh = {name: ClassicalMethod(m.name, m.global_step, m.icp)(source, model)
             for name, m in classical_methods().items() if name in repeatable}
    prepared = []
    to_cloud = baselines._to_cloud
    monkeypatch.setattr(baselines, "_to_cloud",
                        lambda points, name, config: prepared.append(name) or to_cloud(points, name,
                                                                                            config))
    for name, method in classical_methods().items():
        for _ in range(2):
            H = method(source, model)
            if name in repeatable:
                torch.testing.assert_close(H, fresh[name], msg=name)
    assert prepared.count("model") == 6 and prepared.count("source") == 12
    ransac = classical_methods()["RANSAC"]
    other = model[torch.randperm(len(model), generator=torch.Generator().manual_seed(1))]
    for cloud in (model, other, model * 1.0):  # another object; an equal copy is another tensor
        ransac(source, cloud)
    assert len(ransac._model_clouds) == 3 and prepared.count("model") == 9


def test_config_is_frozen():
    with pytest.raises(AttributeError):
        BaselineConfig().inlier_gate = 0.01


def test_missing_open3d_message(monkeypatch, pair):
    source, model, _ = pair
    method = classical_methods()["RANSAC"]
    monkeypatch.setattr(baselines, "o3d", None)
    assert not baselines.open3d_available()
    with pytest.raises(ImportError, match=r"minireg\[baselines\].*libusb-1\.0-0"):
        method(source, model)
    with pytest.raises(ImportError, match="open3d-cpu"):
        classical_methods()
    with pytest.warns(UserWarning, match="Open3D"):
        assert classical_methods(missing_ok=True) == {}


def test_tune_baselines_small_grid(pair):
    source, model, H0 = pair
    samples = [{"source": source, "model": model, "H0": H0,
                "source_centroid": torch.zeros(3), "obj_id": 1}]
    stages = [({"icp_max_dist": (0.0005, 0.02)}, ("ICP",))]  # 0.5 mm: too few matches
    best, log = tune_baselines(samples, stages=stages)
    assert [r["settings"] for r in log] == [{"icp_max_dist": 0.0005}, {"icp_max_dist": 0.02}]
    assert log[1]["score"] == 1.0 > log[0]["score"]
    assert best == BaselineConfig(icp_max_dist=0.02)


def test_refined_improves_a_rough_learned_pose(pair):
    """``refined`` runs any method, then ICP from its pose: a 'network' that returns the true pose
    turned by 4 degrees ends within a degree of it."""
    source, model, H0 = pair
    off = se3_exp(torch.tensor([0.0, 0.0, 0.0, 0.0, math.radians(4), 0.0]))
    calls = []

    def rough(src, mdl):
        calls.append(src.shape)
        return off @ H0

    method = baselines.refined(rough, "rough + ICP")
    assert method.name == "rough + ICP" and method.icp == "plane"
    assert errors(off @ H0, H0)[0] > 3.9
    H = method(source, model)
    assert calls == [source.shape] and H.dtype == torch.float32
    assert errors(H, H0)[0] < 1.0
    stacked = method(source[None].repeat(2, 1, 1), model[None].repeat(2, 1, 1))
    assert stacked.shape == (2, 4, 4) and torch.allclose(stacked[0], H, atol=1e-5)
    from_numpy = baselines.refined(lambda s, m: (off @ H0).numpy(), "numpy + ICP")
    assert torch.allclose(from_numpy(source, model), H, atol=1e-5)  # array-likes work too


def test_refined_rejects_bad_arguments():
    with pytest.raises(TypeError, match="'method' must be a registration method"):
        baselines.refined("Diff-DCP", "x")
    with pytest.raises(ValueError, match="'icp' must be 'plane' or 'point', got 'both'"):
        baselines.refined(lambda s, m: torch.eye(4), "x", icp="both")
