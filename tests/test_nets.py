"""Tests for minireg.nets: shared pieces against oracles, then both surrogate networks."""

import json
import re
import warnings

import pytest
import torch
from torch import nn

from minireg.geometry import weighted_procrustes
from minireg.lie import se3_inverse, so3_exp, transform_points
from minireg.lie_checks import check_se3
from minireg.lie_sampling import random_se3
from minireg.losses import surrogate_l1_loss
from minireg.nets import DCP, RPMNet, build_surrogate
from minireg.nets import common as nets_common
from minireg.nets.attention import attend
from minireg.nets.common import (
    _running_max,
    check_cloud,
    estimate_normals,
    gather,
    knn,
    neighbour_max,
    point_pair_features,
    ppf_histograms,
)
from minireg.nets.sinkhorn import sinkhorn_match

NETS = ["dcp", "rpmnet"]
#: Networks whose matching features a rigid motion of either cloud leaves unchanged.
INVARIANT = [("dcp", {"features": "hist"})]


#: Every surrogate, and the RPMNet variant with attention (``context_heads``).
VARIANTS = [("dcp", {}), ("rpmnet", {}), ("rpmnet", {"features": "hist+xyz", "context_heads": 2}),
            ("dcp", {"features": "hist+xyz", "model_radius": 0.05}),
            ("rpmnet", {"features": "hist+xyz", "context_heads": 2, "model_radius": 0.05})]

pytestmark = pytest.mark.usefixtures("one_thread")


def ellipsoid(n, generator, axes=(0.08, 0.05, 0.03)):
    """``(n, 3)`` points on an ellipsoid surface (metres)."""
    d = torch.randn(n, 3, generator=generator)
    return d / d.norm(dim=-1, keepdim=True) * torch.tensor(axes)


def make_pairs(B=2, N=48, M=96, seed=0, angle=0.5):
    """Centred sources, models and ``H`` with ``transform_points(H, source) = model points``."""
    g = torch.Generator().manual_seed(seed)
    model = torch.stack([ellipsoid(M, g) for _ in range(B)])
    raw = torch.stack([ellipsoid(N, g) for _ in range(B)])  # a second sample of the surface
    H = torch.eye(4).repeat(B, 1, 1)
    H[:, :3, :3] = so3_exp(angle * torch.randn(B, 3, generator=g))
    H[:, :3, 3] = 0.02 * torch.randn(B, 3, generator=g)
    source = transform_points(se3_inverse(H), raw)
    centroid = source.mean(dim=1, keepdim=True)
    shift = torch.eye(4).repeat(B, 1, 1)
    shift[:, :3, 3] = centroid[:, 0]
    return source - centroid, model, H @ shift


def small_net(name, **kwargs):
    torch.manual_seed(0)
    return build_surrogate(name, k=8, **kwargs)


# ---------------------------------------------------------------- shared pieces


def test_knn_and_gather_match_a_naive_loop():
    g = torch.Generator().manual_seed(1)
    x = torch.randn(2, 30, 3, generator=g)
    idx = knn(x, 5)
    for b in range(2):
        for i in range(30):
            d = ((x[b] - x[b, i]) ** 2).sum(-1)
            assert idx[b, i, 0] == i
            assert set(idx[b, i].tolist()) == set(d.argsort()[:5].tolist())
    nb = gather(x, idx)
    assert torch.equal(nb[1, 7, 3], x[1, idx[1, 7, 3]])


def test_neighbour_max_value_and_gradient_equal_amax():
    g = torch.Generator().manual_seed(2)
    x = torch.randn(2, 40, 3, generator=g)
    idx = knn(x, 6)
    v1 = torch.randn(2, 40, 16, generator=g, requires_grad=True)
    v2 = v1.detach().clone().requires_grad_()
    w = torch.randn(2, 40, 16, generator=g)
    out1, out2 = neighbour_max(v1, idx), gather(v2, idx).amax(dim=2)
    assert torch.equal(out1, out2)
    (out1 * w).sum().backward()
    (out2 * w).sum().backward()
    torch.testing.assert_close(v1.grad, v2.grad)
    with torch.no_grad():  # the inference paths (plain amax, running max) give the same values
        assert torch.equal(neighbour_max(v1, idx), out1)
        assert torch.equal(_running_max(v1, idx), out1)


@pytest.mark.parametrize("n_memory", [30, 50])  # cross- and self-attention sizes
def test_attend_equals_the_multihead_attention_module(n_memory):
    g = torch.Generator().manual_seed(3)
    attn = nn.MultiheadAttention(12, 2, batch_first=True)
    query = torch.randn(2, 30, 12, generator=g, requires_grad=True)
    memory = query if n_memory == 30 else torch.randn(2, n_memory, 12, generator=g)
    out = attend(attn, query, memory)
    ref = attn(query, memory, memory, need_weights=False)[0]
    torch.testing.assert_close(out, ref)
    grads = torch.autograd.grad(out.square().sum(), [query, attn.in_proj_weight])
    grads_ref = torch.autograd.grad(ref.square().sum(), [query, attn.in_proj_weight])
    for a, b in zip(grads, grads_ref, strict=True):
        torch.testing.assert_close(a, b)
    with torch.inference_mode():  # where the module takes its fused fast path
        attn.eval()
        torch.testing.assert_close(attend(attn, query, memory),
                                   attn(query, memory, memory, need_weights=False)[0])


@pytest.mark.parametrize("kwargs", [{"bias": False}, {"kdim": 8}, {"add_bias_kv": True}])
def test_attend_refuses_a_module_it_would_compute_wrongly(kwargs):
    with pytest.raises(ValueError, match="packed input weights and biases"):
        attend(nn.MultiheadAttention(12, 2, batch_first=True, **kwargs), torch.zeros(1, 3, 12),
               torch.zeros(1, 3, 12))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_weighted_procrustes_recovers_a_known_transform(dtype):
    g = torch.Generator().manual_seed(3)
    H = random_se3(4, 0.1, generator=g, dtype=dtype)
    x = 0.1 * torch.randn(4, 50, 3, generator=g, dtype=dtype)
    w = torch.rand(4, 50, generator=g, dtype=dtype)
    y = transform_points(H, x)
    y[:, :10] += 1.0  # outliers with zero weight must not matter
    w[:, :10] = 0
    H_hat = weighted_procrustes(x, y, w)
    torch.testing.assert_close(H_hat, H, atol=1e-5 if dtype == torch.float32 else 1e-10, rtol=0)
    check_se3(H_hat)


def test_weighted_procrustes_corrects_reflections():
    g = torch.Generator().manual_seed(4)
    x = 0.1 * torch.randn(3, 40, 3, generator=g)
    y = x * torch.tensor([1.0, 1.0, -1.0])  # a mirror image: the best rotation is not a reflection
    H = weighted_procrustes(x, y)
    assert torch.allclose(torch.linalg.det(H[:, :3, :3]), torch.ones(3), atol=1e-5)
    check_se3(H)


def test_procrustes_backward_matches_finite_differences_and_svd():
    g = torch.Generator().manual_seed(5)
    x = torch.randn(3, 12, 3, generator=g, dtype=torch.float64)
    y = torch.randn(3, 12, 3, generator=g, dtype=torch.float64, requires_grad=True)
    w = torch.rand(3, 12, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda y, w: weighted_procrustes(x, y, w), (y, w))
    # at repeated singular values the generic SVD backward is NaN; ours stays finite
    A = torch.eye(3, dtype=torch.float64).expand(2, 3, 3)
    y_sym = (x[:2] - x[:2].mean(1, keepdim=True)) @ A  # y = x: identity, degenerate spectrum
    y_sym = y_sym.detach().requires_grad_()
    H = weighted_procrustes(x[:2], y_sym)
    (H * torch.randn(2, 4, 4, generator=g, dtype=torch.float64)).sum().backward()
    assert torch.isfinite(y_sym.grad).all()


def _sinkhorn_padded_log_domain(log_alpha, n_iters):
    """RPM-Net's formulation: pad with a zero row and column, normalise in the log domain."""
    L = torch.nn.functional.pad(log_alpha, (0, 1, 0, 1))
    for _ in range(n_iters):
        L = torch.cat([L[:, :-1] - torch.logsumexp(L[:, :-1], 2, keepdim=True), L[:, -1:]], 1)
        L = torch.cat([L[:, :, :-1] - torch.logsumexp(L[:, :, :-1], 1, keepdim=True),
                       L[:, :, -1:]], 2)
    return L[:, :-1, :-1].exp()


@pytest.mark.parametrize("scale", [0.1, 3.0, 100.0])
def test_sinkhorn_matches_the_padded_log_domain_reference(scale):
    g = torch.Generator().manual_seed(6)
    S = scale * torch.randn(2, 20, 30, generator=g, dtype=torch.float64)
    eye = torch.eye(30, dtype=torch.float64).expand(2, 30, 30)
    ref = _sinkhorn_padded_log_domain(S, 5)
    torch.testing.assert_close(sinkhorn_match(S, eye, 5), ref, atol=1e-12, rtol=0)
    torch.testing.assert_close(sinkhorn_match(S.float(), eye.float(), 5).double(), ref,
                               atol=1e-5, rtol=0)
    assert (ref.sum(2) <= 1 + 1e-9).all() and (ref.sum(1) <= 1 + 1e-9).all()


def test_sinkhorn_backward_matches_autograd_of_the_reference():
    g = torch.Generator().manual_seed(7)
    S = 3 * torch.randn(2, 6, 9, generator=g, dtype=torch.float64)
    S.requires_grad_()
    V = torch.randn(2, 9, 4, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda s, v: sinkhorn_match(s, v, 4), (S, V))
    G = torch.randn(2, 6, 4, generator=g, dtype=torch.float64)
    ours = torch.autograd.grad((sinkhorn_match(S, V, 4) * G).sum(), (S, V))
    ref = torch.autograd.grad(((_sinkhorn_padded_log_domain(S, 4) @ V) * G).sum(), (S, V))
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b)


def test_normals_are_outward_and_rotation_equivariant():
    g = torch.Generator().manual_seed(8)
    x = ellipsoid(300, g, axes=(0.05, 0.05, 0.05))[None]  # a sphere: normals are radial
    n = estimate_normals(x, knn(x, 10))
    radial = x / x.norm(dim=-1, keepdim=True)
    assert ((n * radial).sum(-1) > 0.95).all()
    H = random_se3(1, 0.1, generator=g)
    y = transform_points(H, x)
    n_y = estimate_normals(y, knn(y, 10))
    torch.testing.assert_close(n_y, n @ H[:, :3, :3].transpose(-1, -2), atol=1e-4, rtol=0)


def test_point_pair_features_are_invariant_and_offsets_rotate():
    g = torch.Generator().manual_seed(9)
    x = ellipsoid(200, g)[None]
    H = random_se3(1, 0.1, generator=g)
    y = transform_points(H, x)
    idx = knn(x, 8)  # a rigid motion keeps the kNN graph; use the same one for both clouds
    off_x, ppf_x = point_pair_features(x, estimate_normals(x, idx), idx)
    off_y, ppf_y = point_pair_features(y, estimate_normals(y, idx), idx)
    torch.testing.assert_close(ppf_y, ppf_x, atol=1e-3, rtol=0)
    torch.testing.assert_close(off_y, off_x @ H[0, :3, :3].T, atol=1e-6, rtol=0)


# ---------------------------------------------------------------- the networks


@pytest.mark.parametrize(("name", "kwargs"), [("dcp", {}), ("dcp", {"dynamic_graph": True}),
                                            ("dcp", {"features": "hist+xyz"}), *INVARIANT,
                                            ("rpmnet", {}), ("rpmnet", {"radius": None}),
                                            ("rpmnet", {"features": "hist+xyz"})])
def test_forward_shapes_dtype_and_proper_se3(name, kwargs):
    source, model, _ = make_pairs(B=3)
    net = small_net(name, **kwargs).eval()
    with torch.no_grad():
        H = net(source, model)
        H_cached = net(source, model, model_features=net.encode_model(model))
    assert H.shape == (3, 4, 4) and H.dtype == torch.float32
    check_se3(H, "H")
    torch.testing.assert_close(H_cached, H, atol=1e-6, rtol=0)
    net64 = small_net(name, **kwargs).double().eval()
    with torch.no_grad():
        H64 = net64(source.double(), model.double())
    assert H64.dtype == torch.float64
    check_se3(H64, "H64", atol=1e-9)


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS)
def test_cached_model_features_give_the_same_output(name, kwargs):
    source, model, _ = make_pairs(B=2)
    net = small_net(name, **kwargs).eval()
    with torch.no_grad():
        features = net.encode_model(model)
        H_cached = net(source, model, model_features=features)
        H = net(source, model)
        moved = transform_points(random_se3(2, 0.01), source)  # the reverse process moves X_t
        torch.testing.assert_close(net(moved, model, model_features=features),
                                   net(moved, model), atol=1e-6, rtol=0)
    torch.testing.assert_close(H_cached, H, atol=1e-6, rtol=0)


@pytest.mark.parametrize(("name", "kwargs"), [("dcp", {}), ("rpmnet", {}), *INVARIANT,
                                            ("rpmnet", {"features": "hist+xyz"}),
                                            VARIANTS[-1]])
def test_source_graph_of_X_serves_every_rigidly_moved_X_t(name, kwargs):
    source, model, _ = make_pairs(B=2)
    net = small_net(name, **kwargs).eval()
    with torch.no_grad():
        graph = net.encode_source(source)
        for seed in range(3):
            moved = transform_points(random_se3(2, 0.05, generator=torch.Generator().manual_seed(seed)),
                                     source)
            # equal up to float rounding of the recomputed PCA normals (0.02 mm seen; inputs with
            # PPF, RPMNet's default among them, pass every normal's rounding on to the matches:
            # 0.1 mm seen for RPMNet's default on an AMD EPYC, 0.5 mm for PPF-only)
            ppf_inputs = bool(kwargs) or name == "rpmnet"
            torch.testing.assert_close(net(moved, model, source_graph=graph), net(moved, model),
                                       atol=2e-3 if ppf_inputs else 1e-4, rtol=0)


@pytest.mark.parametrize(("name", "kwargs"), INVARIANT)
def test_ppf_features_make_the_prediction_equivariant(name, kwargs):
    """Rotating the source by R and the model by Q turns H into Q H R^-1: the matches do not
    change, only the frames they are expressed in (up to float rounding in the PCA normals)."""
    source, model, _ = make_pairs(B=2, angle=2.5)
    net = small_net(name, **kwargs).eval()
    g = torch.Generator().manual_seed(3)
    R, Q = (so3_exp(3.0 * torch.randn(2, 3, generator=g)) for _ in range(2))
    with torch.no_grad():
        H = net(source, model)
        H_moved = net(source @ R.transpose(-1, -2), model @ Q.transpose(-1, -2))
    TR, TQ = torch.eye(4).repeat(2, 1, 1), torch.eye(4).repeat(2, 1, 1)
    TR[:, :3, :3], TQ[:, :3, :3] = R, Q
    torch.testing.assert_close(H_moved, TQ @ H @ se3_inverse(TR), atol=2e-3, rtol=0)


def test_xyz_features_are_not_rotation_invariant():
    source, model, _ = make_pairs(B=1)
    net = small_net("dcp", features="hist+xyz").eval()
    R = so3_exp(torch.tensor([[0.0, 0.0, 2.0]]))
    with torch.no_grad():
        H, H_moved = net(source, model), net(source @ R.transpose(-1, -2), model)
    assert not torch.allclose(H_moved[:, :3, :3] @ R, H[:, :3, :3], atol=1e-3)


@pytest.mark.parametrize(("name", "kwargs"), [("dcp", {}), ("rpmnet", {}), *INVARIANT])
def test_model_cache_of_distinct_objects_serves_their_pairs(name, kwargs):
    """Training encodes each distinct model once per batch and spreads it with ``select``."""
    source, model, _ = make_pairs(B=2)
    net = small_net(name, **kwargs)
    index = torch.tensor([0, 1, 1, 0])
    sources, models = source[index], model[index]
    H = net(sources, models)
    H_shared = net(sources, models, model_features=net.encode_model(model).select(index))
    torch.testing.assert_close(H_shared, H, atol=1e-5, rtol=0)
    surrogate_l1_loss(H_shared, torch.eye(4).expand(4, 4, 4), sources).backward()
    assert all(p.grad is not None for p in net.parameters() if p.requires_grad)


@pytest.mark.parametrize(("name", "features"), [("dcp", "xyz"), ("dcp", "hist"), ("dcp", "hist+xyz"),
                                              ("rpmnet", "ppf+xyz"), ("rpmnet", "hist+xyz")])
def test_model_radius_makes_the_size_of_an_object_invisible(name, features):
    """With ``model_radius``, both clouds scaled by ``s`` give the same rotation and ``s`` times the
    translation: every object is seen at one size. Without it, inputs with coordinates change
    (the histograms alone do not see the size: their distance bins are relative)."""
    source, model, _ = make_pairs(B=2)
    s = torch.tensor([0.4, 2.5]).view(2, 1, 1)
    extra = {"radius": None} if name == "rpmnet" else {}  # a metric radius would see the size
    for radius, same in ((0.05, True), (None, (name, features) == ("dcp", "hist"))):
        net = small_net(name, features=features, model_radius=radius, **extra).eval()
        with torch.no_grad():
            H, H_scaled = net(source, model), net(source * s, model * s)
            scale = net.encode_model(model * s).scale
        if not same:
            assert not torch.allclose(H_scaled[:, :3, :3], H[:, :3, :3], atol=1e-3)
            continue
        # equal up to float rounding (PCA normals recomputed at another size, Sinkhorn)
        torch.testing.assert_close(H_scaled[:, :3, :3], H[:, :3, :3], atol=5e-4, rtol=0)
        torch.testing.assert_close(H_scaled[:, :3, 3], H[:, :3, 3] * s[:, 0], atol=5e-5, rtol=0)
        if radius:
            centred = model * s - (model * s).mean(1, keepdim=True)
            rms = centred.norm(dim=-1).square().mean(1).sqrt()
            torch.testing.assert_close(scale.view(2), 10.0 * radius / rms)  # coord_scale 10


@pytest.mark.parametrize("name", NETS)
def test_model_radius_config_and_bad_values(name):
    assert small_net(name).config()["model_radius"] is None  # every argument, defaults too
    assert small_net(name, model_radius=0.1).config()["model_radius"] == 0.1
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="model_radius"):
            small_net(name, model_radius=bad)


@pytest.mark.parametrize(("name", "dropped"), [("dcp", "ppf"), ("dcp", "ppf+xyz"), ("rpmnet", "ppf")])
def test_feature_modes_that_were_dropped_are_named(name, dropped):
    with pytest.raises(ValueError, match=f"'features' must be one of .*, got '{re.escape(dropped)}'"):
        small_net(name, features=dropped)


def test_unsigned_ppf_ignore_the_signs_of_the_normals():
    g = torch.Generator().manual_seed(4)
    points = torch.randn(1, 30, 3, generator=g)
    idx = knn(points, 6)
    normals = estimate_normals(points, idx)
    flips = torch.where(torch.rand(1, 30, 1, generator=g) < 0.5, -1.0, 1.0)
    _, signed = point_pair_features(points, normals, idx)
    _, ppf = point_pair_features(points, normals, idx, unsigned=True)
    _, ppf_flipped = point_pair_features(points, normals * flips, idx, unsigned=True)
    torch.testing.assert_close(ppf_flipped, ppf, atol=1e-5, rtol=0)
    assert ppf[..., :3].max() <= torch.pi / 2 + 1e-6 < signed[..., :3].max()


def test_ppf_histograms_are_normalised_and_invariant():
    g = torch.Generator().manual_seed(6)
    points = torch.randn(2, 40, 3, generator=g)
    idx = knn(points, 8)
    normals = estimate_normals(points, idx)
    hist = ppf_histograms(points, normals, idx, bins=5)
    assert hist.shape == (2, 40, 40)
    own = hist[..., :20].view(2, 40, 4, 5)
    torch.testing.assert_close(own.sum(-1), torch.ones(2, 40, 4))  # one unit per PPF channel
    assert (hist >= 0).all()
    R = so3_exp(torch.tensor([[0.3, -2.0, 1.0]]))
    flips = torch.where(torch.rand(2, 40, 1, generator=g) < 0.5, -1.0, 1.0)
    moved = ppf_histograms(points @ R.transpose(-1, -2) + 0.5, normals @ R.transpose(-1, -2) * flips,
                           idx, bins=5)
    torch.testing.assert_close(moved, hist, atol=1e-5, rtol=0)


def test_bad_features_are_named():
    with pytest.raises(ValueError, match="'features' must be one of"):
        DCP(features="rgb")
    with pytest.raises(ValueError, match="'features' must be one of"):
        RPMNet(features="xyz")
    with pytest.raises(ValueError, match="'context_heads' must be 0 or a divisor of 'feat_dim'"):
        RPMNet(feat_dim=32, context_heads=3)


def test_rpmnet_without_attention_has_no_attention_weights():
    """``context_heads=0`` adds no parameter (the config records every argument, 0 too)."""
    plain, attended = small_net("rpmnet"), small_net("rpmnet", context_heads=2)
    assert plain.config()["context_heads"] == 0 and attended.config()["context_heads"] == 2
    assert not any(n.startswith("context.") for n, _ in plain.named_parameters())
    assert any(n.startswith("context.") for n, _ in attended.named_parameters())


def test_with_options_changes_a_weightless_option_and_keeps_the_weights():
    torch.manual_seed(0)
    net = RPMNet(num_iter_train=2).eval()
    chosen = net.with_options(num_iter_reverse=4)
    assert chosen is not net and not chosen.training
    assert chosen.config() == {**net.config(), "num_iter_reverse": 4}
    assert all(torch.equal(chosen.state_dict()[k], v) for k, v in net.state_dict().items())
    assert chosen.reverse_kwargs(5) == {"num_iter": 4} and net.reverse_kwargs(5) == {"num_iter": 2}
    X, M = torch.randn(1, 64, 3) * 0.05, torch.randn(1, 128, 3) * 0.05
    with torch.no_grad():  # one call keeps num_iter_eval: the same network, the same output
        assert torch.equal(chosen(X, M), net(X, M))
    assert net.train().with_options(num_iter_eval=3).training
    with pytest.raises(ValueError, match=r"RPMNet.with_options: \['feat_dim'\] not among its"):
        net.with_options(feat_dim=16)
    with pytest.raises(ValueError, match="'num_iter_reverse' must be None or >= 1"):
        net.with_options(num_iter_reverse=0)


def test_rpmnet_inner_iterations_inside_the_reverse_process():
    """``num_iter_reverse`` (a per-checkpoint setting) replaces ``num_iter_train`` inside a
    several-step reverse process only; without it (None) ``num_iter_train`` runs."""
    default, chosen = RPMNet(num_iter_train=2), RPMNet(num_iter_train=2, num_iter_reverse=3)
    assert default.config()["num_iter_reverse"] is None
    assert RPMNet(**chosen.config()).config() == chosen.config()
    assert default.reverse_kwargs(5) == {"num_iter": 2} and chosen.reverse_kwargs(5) == {"num_iter": 3}
    assert default.reverse_kwargs(1) == chosen.reverse_kwargs(1) == {}  # one call: num_iter_eval
    with pytest.raises(ValueError, match="'num_iter_reverse' must be None or >= 1, got 0"):
        RPMNet(num_iter_reverse=0)


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS)
def test_batch_elements_and_point_order_are_independent(name, kwargs):
    source, model, _ = make_pairs(B=2)
    net = small_net(name, **kwargs).eval()
    g = torch.Generator().manual_seed(10)
    with torch.no_grad():
        H = net(source, model)
        H1 = net(source[1:], model[1:])
        perm_s, perm_m = torch.randperm(source.shape[1], generator=g), torch.randperm(
            model.shape[1], generator=g)
        H_perm = net(source[:, perm_s], model[:, perm_m])
    torch.testing.assert_close(H1, H[1:], atol=1e-4, rtol=0)  # float order differs with B
    torch.testing.assert_close(H_perm, H, atol=1e-4, rtol=0)


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS)
def test_config_round_trip(name, kwargs):
    net = small_net(name, **kwargs)
    config = json.loads(json.dumps(net.config()))
    rebuilt = build_surrogate(name, **config)
    assert rebuilt.config() == net.config()
    rebuilt.load_state_dict(net.state_dict())
    assert sum(p.numel() for p in build_surrogate(name).parameters()) < 300_000


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS)
def test_every_parameter_gets_a_finite_nonzero_gradient(name, kwargs):
    source, model, H_true = make_pairs(B=2)
    net = small_net(name, **kwargs).train()
    surrogate_l1_loss(net(source, model), H_true, source).backward()
    for pname, p in net.named_parameters():
        assert p.grad is not None, pname
        assert torch.isfinite(p.grad).all(), pname
        assert p.grad.abs().sum() > 0, pname


@pytest.mark.parametrize(("name", "kwargs"), VARIANTS)
def test_overfits_one_batch(name, kwargs):
    source, model, H_true = make_pairs(B=4, N=64, M=128, seed=11)
    net = small_net(name, **kwargs).train()
    optimiser = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(30):
        optimiser.zero_grad()
        loss = surrogate_l1_loss(net(source, model), H_true, source)
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    assert min(losses[-5:]) < 0.5 * losses[0], losses


def test_rpmnet_iterations_switch_with_train_and_eval():
    source, model, _ = make_pairs(B=2)
    net = small_net("rpmnet")
    with torch.no_grad():
        net.train()
        assert torch.equal(net(source, model), net(source, model, num_iter=2))
        net.eval()
        H5 = net(source, model)
        assert torch.equal(H5, net(source, model, num_iter=5))
        assert not torch.allclose(H5, net(source, model, num_iter=1))


def test_rpmnet_moved_source_geometry_is_the_rotated_cached_one():
    """The shortcut used between inner iterations equals recomputing the moved source's features."""
    source, _, _ = make_pairs(B=2)
    net = small_net("rpmnet", radius=0.02)
    H = random_se3(2, 0.05, generator=torch.Generator().manual_seed(12))
    offsets, graph = net._geometry(source)
    offsets_moved, graph_moved = net._geometry(transform_points(H, source))
    R = H[:, None, None, :3, :3]
    torch.testing.assert_close(offsets_moved, (R @ offsets.unsqueeze(-1)).squeeze(-1),
                               atol=1e-5, rtol=0)
    torch.testing.assert_close(graph_moved.ppf, graph.ppf, atol=1e-3, rtol=0)
    assert torch.equal(graph_moved.idx, graph.idx)
    # the reverse process reuses the graph of X for X_t: offsets recomputed, the rest kept
    offsets_cached, _ = net._geometry(transform_points(H, source), graph)
    torch.testing.assert_close(offsets_cached, offsets_moved, atol=1e-6, rtol=0)


def test_rpmnet_hist_features_are_invariant_and_its_coordinates_are_not():
    """``hist+xyz``: the histograms a rigid motion leaves unchanged join coordinate features that
    it does not, so the reverse process still sees where the source is."""
    source = make_pairs(B=2)[0]
    net = small_net("rpmnet", features="hist+xyz").eval()
    H = random_se3(2, 2.0, generator=torch.Generator().manual_seed(5))
    moved = transform_points(H, source)
    graph, graph_moved = net.encode_source(source), net.encode_source(moved)
    assert graph.hist.shape == (2, source.shape[1], 64)
    torch.testing.assert_close(graph_moved.hist, graph.hist, atol=1e-4, rtol=0)
    assert small_net("rpmnet").encode_source(source).hist is None  # the other modes carry none
    scaled = source * net.coord_scale  # the PPF handed in (computed once) give the same histograms
    idx = knn(scaled, net.k)
    torch.testing.assert_close(graph.hist, ppf_histograms(scaled, estimate_normals(scaled, idx), idx))
    with torch.no_grad():
        f = net.features(source * net.coord_scale, *net._geometry(source)[:1], graph.ppf, graph.hist)
        offsets_m, _ = net._geometry(moved)
        f_moved = net.features(moved * net.coord_scale, offsets_m, graph_moved.ppf, graph_moved.hist)
    assert (f - f_moved).abs().max() > 1e-3


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("name", NETS)
def test_bad_inputs_raise_value_errors_naming_the_argument(name):
    source, model, _ = make_pairs(B=2)
    net = small_net(name)
    nan_source = source.clone()
    nan_source[0, 3, 1] = float("nan")
    inf_model = model.clone()
    inf_model[1, 0, 0] = float("inf")
    cases = [
        ((nan_source, model), "'source' contains NaN"),
        ((source, inf_model), "'model' contains NaN or infinite"),
        ((source[:, :0], model), "'source' is empty"),
        ((source[0], model), r"'source' must have shape \(B, N, 3\)"),
        ((source, model[..., :2]), r"'model' must have shape \(B, N, 3\)"),
        ((source[:, :5], model), "'source' has 5 points, fewer than the 8"),
        ((source, model[:1]), "different batch sizes"),
        ((source.double(), model.double()), "'source' has dtype torch.float64"),
    ]
    for args, message in cases:
        with pytest.raises(ValueError, match=message):
            net(*args)
    with pytest.raises(ValueError, match="'model' has 3 points"):
        net.encode_model(model[:, :3])
    with pytest.raises(ValueError, match="different 'model'"):
        net(source, model, model_features=net.encode_model(model + 0.01))
    other = small_net("rpmnet" if name == "dcp" else "dcp")
    with pytest.raises(TypeError, match="'model_features' must be the .*ModelCache returned by"):
        net(source, model, model_features=other.encode_model(model))
    with pytest.raises(ValueError, match="'source_graph' was computed for a cloud of shape"):
        net(source, model, source_graph=net.encode_source(source[:, :20]))
    with pytest.raises(TypeError, match="'source_graph' must be the .*SourceGraph returned by"):
        net(source, model, source_graph=other.encode_source(source))


def test_other_bad_arguments():
    with pytest.raises(ValueError, match="unknown surrogate"):
        build_surrogate("pointnetlk")
    with pytest.raises(TypeError, match="'points' must be a torch.Tensor"):
        check_cloud([[0.0, 0.0, 0.0]], "points")
    with pytest.raises(ValueError, match="'emb_dims'"):
        DCP(emb_dims=30, heads=4)
    with pytest.raises(ValueError, match="'k' must be >= 3"):
        RPMNet(k=2)
    with pytest.raises(ValueError, match="'num_iter' must be >= 1"):
        source, model, _ = make_pairs(B=1)
        small_net("rpmnet")(source, model, num_iter=0)


def test_check_cloud_warns_once_per_name_about_clouds_not_in_metres(monkeypatch):
    monkeypatch.setattr(nets_common, "_warned_extent", set())  # forget earlier warnings
    g = torch.Generator().manual_seed(13)
    metres = ellipsoid(100, g)[None]  # about 16 cm across
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_cloud(metres, "model")
        check_cloud(metres * 30, "model")  # about 4.7 m: below the 5 m limit
    with pytest.warns(UserWarning, match=r"'model' spans 1\d\d\.\d \(.*\), more than 5 m: minireg "
                                         r"expects metres; is 'model' in millimetres\?"):
        assert check_cloud(metres * 1000, "model") is not None
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_cloud(metres * 1000, "model")  # once per cloud name
    with pytest.warns(UserWarning, match="'source' spans"):
        check_cloud(metres * 1000, "source")


def test_check_cloud_tells_an_overflowing_span_from_non_finite_points(monkeypatch):
    monkeypatch.setattr(nets_common, "_warned_extent", set())
    huge = torch.tensor([[[-3e38, 0.0, 0.0], [3e38, 0.0, 0.0]]])  # finite; max - min is inf
    with pytest.warns(UserWarning, match="'points' spans inf"):
        check_cloud(huge, "points")
    for bad in (float("nan"), float("inf"), -float("inf")):
        cloud = huge.clone()
        cloud[0, 1, 2] = bad
        with pytest.raises(ValueError, match="'points' contains NaN or infinite"):
            check_cloud(cloud, "points")
