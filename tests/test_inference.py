"""Tests for minireg.inference: the Registrar's inputs, and checkpoints that are bad or foreign."""

import json
import pickle
import warnings
from fractions import Fraction

import numpy as np
import pytest
import torch

from minireg.checkpoint import CHECKPOINT_DIR, load_checkpoint, save_checkpoint
from minireg.diffusion import DiffusionConfig
from minireg.inference import Registrar
from minireg.inference_config import InferenceConfig
from minireg.lie import transform_points
from minireg.lie_sampling import random_se3
from minireg.nets import build_surrogate
from minireg.nets import common as nets_common

TINY_DCP = {"k": 8, "edge_channels": [16, 16], "emb_dims": 16, "heads": 2, "ff_dims": 32}


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture
def fresh_units_warning(monkeypatch):
    """Forget which clouds were already warned about, so this test sees the warning."""
    monkeypatch.setattr(nets_common, "_warned_extent", set())


def tiny_net():
    torch.manual_seed(0)
    return build_surrogate("dcp", **TINY_DCP).eval()


def pair(B=2, N=40, seed=0):
    """``(B, N, 3)`` source and model clouds (metres, ~10 cm objects)."""
    g = torch.Generator().manual_seed(seed)
    model = 0.05 * torch.randn(B, N, 3, generator=g)
    H = random_se3(B, trans_scale=0.02, generator=g)
    return transform_points(torch.linalg.inv(H), model), model


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A tiny checkpoint written by ``save_checkpoint``, and its network."""
    net = tiny_net()
    path = tmp_path_factory.mktemp("ckpt") / "tiny.pt"
    save_checkpoint(path, net, "dcp", DiffusionConfig(), {"name": "tiny"})
    return path, net


# ---------------------------------------------------------------- Registrar inputs


def test_registrar_takes_numpy_arrays_and_nested_lists():
    source, model = pair()
    reg = Registrar(tiny_net(), steps=2)
    H = reg(source, model)
    H1 = reg(source[1], model[1])
    np.testing.assert_allclose(reg(source.double().numpy(), model.numpy()), H, atol=1e-6)
    np.testing.assert_allclose(reg(source[1].tolist(), model[1].tolist()), H1, atol=1e-6)
    out = reg(source[1].numpy(), model[1].tolist())
    assert isinstance(out, torch.Tensor) and out.shape == (4, 4) and out.dtype == torch.float32
    H64 = Registrar(tiny_net().double(), steps=2)(source.numpy(), model.numpy())
    assert H64.dtype == torch.float64 and H64.shape == (2, 4, 4)


def test_registrar_rejects_what_it_cannot_take():
    source, model = pair()
    reg = Registrar(tiny_net(), steps=1)
    with pytest.raises(TypeError, match=r"'source' must be a tensor, numpy array or nested list"):
        reg("cloud.ply", model)
    with pytest.raises(TypeError, match=r"'model' must be .* got dict"):
        reg(source, {"points": model})
    with pytest.raises(TypeError, match="'model' must be .* got NoneType"):
        reg(source, None)
    with pytest.raises(TypeError, match="'source' must be .* of numbers; converting it failed"):
        reg([[0.0, 0.0, 0.0], [1.0, 2.0]], model[0])  # ragged
    with pytest.raises(TypeError, match="'model' must be .* of numbers"):
        reg(source[0], np.array([["a", "b", "c"]] * 40))
    with pytest.raises(ValueError, match=r"'source' must have shape \(N, 3\) or \(B, N, 3\), "
                                         r"got \(40, 2\)"):
        reg(source[0, :, :2].numpy(), model[0])
    with pytest.raises(ValueError, match=r"'model' must have shape .* got \(120,\)"):
        reg(source[0], model[0].reshape(-1))
    with pytest.raises(ValueError, match="both be single clouds"):
        reg(source[0], model)


@pytest.mark.parametrize("steps", [0, -1, 2.5, True, "5"])
def test_registrar_rejects_steps_below_one(steps):
    with pytest.raises(ValueError, match="'steps' must be an integer >= 1"):
        Registrar(tiny_net(), steps=steps)


def test_registrar_runs_the_inference_schedule_it_is_given():
    trained_cosine = DiffusionConfig(schedule="cosine")
    default = Registrar(tiny_net(), trained_cosine, steps=5)
    assert default.config.schedule is None and default.schedule.name == "cosine5"
    linear = Registrar(tiny_net(), trained_cosine, steps=5, schedule="linear")
    expected = DiffusionConfig(schedule="linear").inference_schedule(5)
    torch.testing.assert_close(linear.schedule.betas, expected.betas, rtol=0, atol=0)
    assert linear.diffusion == trained_cosine  # the network's own config is left as it was
    source, model = pair()
    assert not torch.equal(default(source, model), linear(source, model))
    with pytest.raises(ValueError, match=r"'schedule' must be None or one of \('cosine', 'linear'\), "
                                         "got 'sigmoid'"):
        Registrar(tiny_net(), schedule="sigmoid")


def test_registrar_settings_are_one_config_and_positional_steps_are_refused():
    config = InferenceConfig(steps=2, n_source=16)
    reg = Registrar(tiny_net(), None, config, starts=4)  # a field overridden by name
    assert reg.config == InferenceConfig(steps=2, n_source=16, starts=4) and config.starts == 1
    with pytest.raises(TypeError, match=r"'config' must be an InferenceConfig, got int 5 "
                                        r"\(steps are a keyword"):
        Registrar(tiny_net(), None, 5)
    with pytest.raises(TypeError, match=r"InferenceConfig has no field\(s\) \['inference_schedule'\]"):
        Registrar(tiny_net(), inference_schedule="linear")


def test_registrar_from_checkpoint_runs_its_cards_settings(tmp_path):
    net = tiny_net()
    card = {"name": "mine", "inference": InferenceConfig(steps=3, schedule="linear").to_card("val")}
    save_checkpoint(tmp_path / "mine.pt", net, "dcp", DiffusionConfig(), card)
    reg = Registrar.from_checkpoint(tmp_path / "mine.pt", starts=4)
    assert reg.config == InferenceConfig(steps=3, schedule="linear", starts=4)
    assert reg.schedule.name == "linear3" and reg.card == card
    source, model = pair()
    direct = Registrar(net, DiffusionConfig(), InferenceConfig(steps=3, schedule="linear", starts=4))
    torch.testing.assert_close(reg(source, model), direct(source, model), rtol=0, atol=0)


def test_icp_model_normals_are_computed_once_per_model_cloud(monkeypatch):
    from minireg import inference

    calls = []
    real = inference.model_normals
    monkeypatch.setattr(inference, "model_normals", lambda m: calls.append(1) or real(m))
    source, model = pair()
    registrar = Registrar(tiny_net(), DiffusionConfig(), steps=1, refine_iters=2)
    first = registrar(source, model)
    torch.testing.assert_close(registrar(source, model), first, rtol=0, atol=0)
    assert len(calls) == 1  # the second call found the first one's normals
    registrar(source, model + 0.01)  # another cloud: its own normals
    assert len(calls) == 2


def test_refine_starts_keeps_the_start_that_fits_best_after_icp():
    from minireg.icp import icp
    from minireg.starts import fit_error, start_rotations

    net = tiny_net()
    source, model = pair(B=3)
    one = Registrar(net, DiffusionConfig(), steps=2)
    candidates = []  # each start by hand: turn the scan, register, map back, refine
    for R in start_rotations(4):
        turn = torch.eye(4).repeat(3, 1, 1)
        turn[:, :3, :3] = R
        H = one(transform_points(turn, source), model) @ turn
        candidates.append(icp(source, model, H, 3, 0.1))
    candidates = torch.stack(candidates, dim=1)  # (B, K, 4, 4)
    fits = torch.stack([fit_error(transform_points(candidates[:, k], source), model)
                        for k in range(4)], dim=1)
    expected = candidates[torch.arange(3), fits.argmin(dim=1)]
    refined = Registrar(net, DiffusionConfig(), steps=2, starts=4, refine_iters=3,
                        refine_starts=True)
    torch.testing.assert_close(refined(source, model), expected, rtol=0, atol=1e-5)
    with pytest.raises(TypeError, match="'refine_starts' must be True or False, got 1"):
        InferenceConfig(refine_starts=1)


def test_turn_search_keeps_the_best_fit_of_the_pose_and_its_six_refined_turns():
    from minireg.icp import icp
    from minireg.starts import fit_error, local_turns

    net = tiny_net()
    source, model = pair(B=3)
    settings = {"steps": 2, "starts": 4, "refine_iters": 3, "refine_starts": True}
    plain = Registrar(net, DiffusionConfig(), **settings)(source, model)
    searched = Registrar(net, DiffusionConfig(), **settings, refine_turns_deg=20.0)
    turned = local_turns(plain, source, 20.0)  # (B, 6, 4, 4), by hand: refine each, compare
    refined = torch.stack([icp(source, model, turned[:, k], 3, 0.1) for k in range(6)], dim=1)
    poses = torch.cat([plain[:, None], refined], dim=1)  # (B, 7, 4, 4)
    fits = torch.stack([fit_error(transform_points(poses[:, k], source), model)
                        for k in range(7)], dim=1)
    expected = poses[torch.arange(3), fits.argmin(dim=1)]
    H = searched(source, model)
    torch.testing.assert_close(H, expected, rtol=0, atol=1e-5)
    assert (fit_error(transform_points(H, source), model)
            <= fit_error(transform_points(plain, source), model) + 1e-7).all()  # never worse
    one = Registrar(net, DiffusionConfig(), steps=2, refine_iters=3, refine_turns_deg=20.0)
    H1, trajectory = one(source[0], model[0], return_trajectory=True)  # one start, one pair
    assert H1.shape == (4, 4) and trajectory.shape == (3, 4, 4)
    for bad in (-1.0, 180.0, True):
        with pytest.raises(ValueError, match="'refine_turns_deg' must be a number of degrees"):
            InferenceConfig(refine_iters=3, refine_turns_deg=bad)
    with pytest.raises(ValueError, match="'refine_turns_deg' \\(20.0\\) needs ICP"):
        InferenceConfig(refine_turns_deg=20.0)


def test_accept_fit_runs_every_start_only_for_the_pairs_the_first_leaves_poorly_fit():
    from minireg.starts import fit_error

    net = tiny_net()
    source, model = pair(B=4)
    settings = {"steps": 2, "starts": 4, "refine_iters": 3}
    one = Registrar(net, DiffusionConfig(), **{**settings, "starts": 1})(source, model)
    every = Registrar(net, DiffusionConfig(), **settings)(source, model)
    fit_one = fit_error(transform_points(one, source), model)
    fit_every = fit_error(transform_points(every, source), model)
    assert fit_one.min() < fit_one.max()  # the pairs differ, so a threshold splits them

    def cascade(accept_fit, trajectory=False):
        return Registrar(net, DiffusionConfig(), **settings, accept_fit=accept_fit)(
            source, model, return_trajectory=trajectory)

    torch.testing.assert_close(cascade(1.0), one, rtol=0, atol=0)  # every pair fits: one start
    better = torch.where((fit_every < fit_one)[:, None, None], every, one)
    torch.testing.assert_close(cascade(1e-9), better, rtol=0, atol=0)  # none fits: the better of two
    split = float(fit_one.median())  # the pairs above it redo, the rest keep their first pose
    redo = (fit_one > split) & (fit_every < fit_one)
    assert redo.any() and ((fit_every < fit_one) & ~redo).any()  # one redone, one better kept out
    torch.testing.assert_close(cascade(split), torch.where(redo[:, None, None], every, one),
                               rtol=0, atol=0)
    H, trajectory = cascade(split, trajectory=True)
    assert trajectory.shape == (3, 4, 4, 4)  # steps + 1, B: each pair's path, from its kept start
    torch.testing.assert_close(H, cascade(split), rtol=0, atol=0)
    with pytest.raises(ValueError, match="'accept_fit' must be a number of metres > 0, got 0"):
        InferenceConfig(accept_fit=0)


def test_registrar_refines_the_kept_pose_with_icp_and_runs_a_cards_preset(tmp_path):
    from minireg.icp import icp

    net = tiny_net()
    source, model = pair()
    plain = Registrar(net, DiffusionConfig(), steps=2, starts=4)
    refined = Registrar(net, DiffusionConfig(), steps=2, starts=4, refine_iters=7,
                        refine_max_dist=0.05)
    expected = icp(source, model, plain(source, model), 7, 0.05)
    torch.testing.assert_close(refined(source, model), expected, rtol=0, atol=0)
    H, trajectory = refined(source, model, return_trajectory=True)  # the path itself is unrefined
    torch.testing.assert_close(H, expected, rtol=0, atol=0)
    torch.testing.assert_close(trajectory, plain(source, model, return_trajectory=True)[1])

    card = {"name": "mine", "inference": InferenceConfig(steps=2).to_card(),
            "presets": {"best": {"starts": 4, "refine_iters": 7, "refine_max_dist": 0.05,
                                 "note": "chosen on val"}}}
    save_checkpoint(tmp_path / "mine.pt", net, "dcp", DiffusionConfig(), card)
    best = Registrar.from_checkpoint(tmp_path / "mine.pt", preset="best")
    assert best.config == InferenceConfig(steps=2, starts=4, refine_iters=7, refine_max_dist=0.05)
    torch.testing.assert_close(best(source, model), expected, rtol=0, atol=0)
    assert Registrar.from_checkpoint(tmp_path / "mine.pt", preset="best", starts=1).config.starts == 1
    with pytest.raises(ValueError, match=r"no preset 'fast'; its card names \['best'\]"):
        Registrar.from_checkpoint(tmp_path / "mine.pt", preset="fast")
    with pytest.raises(ValueError, match="'refine_iters' must be an integer >= 0, got -1"):
        InferenceConfig(refine_iters=-1)
    with pytest.raises(ValueError, match="'refine_max_dist' must be a number of metres > 0"):
        InferenceConfig(refine_max_dist=0)


def test_registrar_rejects_bad_point_counts():
    with pytest.raises(ValueError, match="'n_source' must be an integer >= 1, got -5"):
        Registrar(tiny_net(), n_source=-5)  # would silently drop the last 5 points
    with pytest.raises(ValueError, match="'n_model' must be an integer >= 1, got 0"):
        Registrar(tiny_net(), n_model=0)


# ---------------------------------------------------------------- the per-object model cache


def counting(net):
    """``net`` with a counter of its ``encode_model`` calls (``net.encodings``)."""
    net.encodings = 0
    encode = net.encode_model

    def encode_model(model):
        net.encodings += 1
        return encode(model)

    net.encode_model = encode_model
    return net


@pytest.mark.parametrize("name", ["dcp", "rpmnet"])
def test_model_cache_encodes_each_object_once_and_changes_nothing(name):
    torch.manual_seed(0)
    kwargs = TINY_DCP if name == "dcp" else {}
    net = counting(build_surrogate(name, **kwargs).eval())
    cached, uncached = Registrar(net, steps=3), Registrar(net, steps=3, model_cache_size=0)
    sources, models = pair(B=3, N=48)
    for _ in range(2):
        for source, model in zip(sources, models, strict=True):
            assert torch.equal(cached(source, model), uncached(source, model))
    assert net.encodings == 3 + 6  # the cached Registrar: once per object; the other every call


def test_model_cache_sees_a_changed_cloud_and_changed_weights():
    source, model = pair(B=1)
    net = counting(tiny_net())
    reg = Registrar(net, steps=2)
    reg(source, model)
    model.mul_(1.1)  # the same tensor, changed in place
    assert torch.equal(reg(source, model), Registrar(tiny_net(), steps=2)(source, model))
    other = build_surrogate("dcp", **TINY_DCP)
    net.load_state_dict(other.state_dict())  # new weights in the same network
    assert torch.equal(reg(source, model), Registrar(other.eval(), steps=2)(source, model))
    assert net.encodings == 3


def test_model_cache_is_cleared_after_weights_changed_without_a_version_bump():
    """Writes through ``.data`` (and a fused Adam step) leave the tensors' version counters as
    they were: ``clear_cache()`` says the weights changed. Another network assigned to the
    registrar is noticed by itself."""
    source, model = pair(B=1)
    reg = Registrar(tiny_net(), steps=2)
    reg(source, model)
    fresh = build_surrogate("dcp", **TINY_DCP)
    with torch.no_grad():
        for p, q in zip(reg.net.parameters(), fresh.parameters(), strict=True):
            p.data.copy_(q)  # no version bump
    reg.clear_cache()
    assert torch.equal(reg(source, model), Registrar(fresh.eval(), steps=2)(source, model))
    torch.manual_seed(5)
    reg.net = build_surrogate("dcp", **TINY_DCP).eval()  # another network, same architecture
    assert torch.equal(reg(source, model), Registrar(reg.net, steps=2)(source, model))


def test_model_cache_keeps_the_latest_objects():
    sources, models = pair(B=4)
    net = counting(tiny_net())
    reg = Registrar(net, steps=1, model_cache_size=2)
    for i in (0, 1, 2, 0):  # 0 was evicted by 2
        reg(sources[i], models[i])
    assert net.encodings == 4 and len(reg._model_caches) == 2
    reg(sources[2], models[2])
    assert net.encodings == 4


@pytest.mark.parametrize("starts", [1, 12])
def test_registrar_names_a_batch_mismatch_with_any_number_of_starts(starts):
    sources, models = pair(B=3)
    with pytest.raises(ValueError, match="Registrar: 'source' and 'model' have different batch "
                                         "sizes: 3 and 1"):
        Registrar(tiny_net(), steps=1, starts=starts)(sources, models[:1])


@pytest.mark.parametrize("size", [-1, 1.5, True, "8"])
def test_registrar_rejects_a_bad_model_cache_size(size):
    with pytest.raises(ValueError, match="'model_cache_size' must be an integer >= 0"):
        Registrar(tiny_net(), model_cache_size=size)


# ---------------------------------------------------------------- clouds not in metres


def test_clouds_in_millimetres_warn_once_naming_the_cloud(fresh_units_warning):
    source, model = pair()
    reg = Registrar(tiny_net(), steps=2)
    with pytest.warns(UserWarning, match=r"'model' spans .* more than 5 m: minireg expects metres"):
        reg(source, model * 1000)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        reg(source, model * 1000)  # once per process per cloud name
        reg(source, model)  # metres: no warning
    with pytest.warns(UserWarning, match=r"'source' spans \d+"):
        reg(source * 1000, model)


@pytest.mark.parametrize("name", ["dcp", "rpmnet"])
def test_every_surrogate_warns_about_millimetres(name, fresh_units_warning):
    source, model = pair()
    torch.manual_seed(0)
    net = build_surrogate(name, k=8).eval()
    with torch.no_grad(), pytest.warns(UserWarning, match="'source' spans .* expects metres"):
        net(source * 1000, model)


def test_metre_clouds_do_not_warn(fresh_units_warning):
    source, model = pair()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Registrar(tiny_net(), steps=2)(source * 10, model * 10)  # 2-3 m across: still metres


# ---------------------------------------------------------------- checkpoints


def test_shipped_checkpoint_still_loads_by_name():
    if not (CHECKPOINT_DIR / "diff-dcp.pt").exists():
        pytest.skip("checkpoints not shipped")
    net, diffusion, card = load_checkpoint("diff-dcp")
    assert card["name"] == "diff-dcp" and diffusion.inference_steps >= 1
    assert not net.training


def test_good_checkpoint_round_trips(checkpoint):
    path, net = checkpoint
    net2, diffusion, card = load_checkpoint(path)
    assert card == {"name": "tiny"} and diffusion == DiffusionConfig()
    for key, value in net.state_dict().items():
        assert torch.equal(net2.state_dict()[key], value), key


def _write(path, data):
    path.write_bytes(data) if isinstance(data, bytes) else path.write_text(data)
    return path


def test_corrupt_checkpoints_name_the_file(checkpoint, tmp_path):
    good = checkpoint[0].read_bytes()
    rng = np.random.default_rng(0)
    cases = {
        "truncated.pt": good[: len(good) // 2],
        "random.pt": rng.bytes(4096),
        "empty.pt": b"",
        "card.json": json.dumps({"name": "tiny"}),
        "pickled.pt": pickle.dumps({"net": "dcp", "weights": Fraction(1, 3)}, protocol=2),
    }
    for name, data in cases.items():
        path = _write(tmp_path / name, data)
        with pytest.raises(ValueError, match=rf"checkpoint .*{name} cannot be read"):
            load_checkpoint(path)
    (tmp_path / "folder.pt").mkdir()
    with pytest.raises(ValueError, match="folder.pt cannot be read"):
        load_checkpoint(tmp_path / "folder.pt")


def test_foreign_checkpoints_say_what_is_missing(checkpoint, tmp_path):
    net = checkpoint[1]
    stored = torch.load(checkpoint[0], weights_only=True)
    cases = [
        (net.state_dict(), "bare.pt", "is not a minireg checkpoint: it is a bare state_dict"),
        ({"epoch": 3, "weights": net.state_dict()}, "other.pt", r"missing key\(s\) \['net', "),
        ({k: v for k, v in stored.items() if k != "diffusion"}, "nodiff.pt",
         r"missing key\(s\) \['diffusion'\]"),
        ([1, 2, 3], "list.pt", "it holds a list, not a dict"),
        ({**stored, "net_config": [16]}, "cfg.pt", "'net_config' must be a dict, got list"),
        ({**stored, "net": "pointnetlk"}, "net.pt", "cannot build 'pointnetlk'"),
        ({**stored, "net_config": {**stored["net_config"], "depth": 3}}, "kw.pt",
         "cannot build 'dcp'.*depth"),
        ({**stored, "diffusion": {"steps": 5}}, "dc.pt", "'diffusion' does not fit DiffusionConfig"),
        ({**stored, "diffusion": {**stored["diffusion"], "inference_steps": 0}}, "zero.pt",
         "inference_steps"),
    ]
    for obj, name, message in cases:
        torch.save(obj, tmp_path / name)
        with pytest.raises(ValueError, match=message) as info:
            load_checkpoint(tmp_path / name)
        assert name in str(info.value)


def test_a_card_that_is_not_json_names_the_card(checkpoint, tmp_path):
    path = tmp_path / "carded.pt"
    path.write_bytes(checkpoint[0].read_bytes())
    path.with_suffix(".json").write_text("{not json")
    with pytest.raises(ValueError, match=r"card .*carded.json cannot be read as JSON"):
        load_checkpoint(path)
    path.with_suffix(".json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="must hold a JSON object, got list"):
        load_checkpoint(path)


@pytest.mark.parametrize("steps", [0, -3])
def test_save_checkpoint_rejects_inference_steps_below_one(steps, tmp_path):
    path = tmp_path / "bad.pt"
    diffusion = DiffusionConfig()
    object.__setattr__(diffusion, "inference_steps", steps)  # as `--inference-steps 0` made it
    with pytest.raises(ValueError, match=f"'inference_steps' must be an integer >= 1, got {steps}"):
        save_checkpoint(path, tiny_net(), "dcp", diffusion, {})
    assert not path.exists() and not path.with_suffix(".json").exists()


@pytest.mark.parametrize("path", sorted(CHECKPOINT_DIR.rglob("*.pt")),
                         ids=lambda p: str(p.relative_to(CHECKPOINT_DIR)))
def test_every_shipped_checkpoint_loads_is_small_and_has_a_full_card(path):
    """Every committed checkpoint, in any dataset folder: it loads, stays under the 5 MB of the
    issues, and its card says what it was trained on, how, for how long and how it scored."""
    _, diffusion, card = load_checkpoint(path)
    assert path.stat().st_size < 5 * 2**20
    assert {"command", "data", "wall_minutes", "machine", "epochs_completed",
            "test_metrics"} <= set(card), sorted(card)
    assert card["train_config"]["diffusion"] == {**card["train_config"]["diffusion"],
                                                 "schedule": diffusion.schedule, "T": diffusion.T}


def test_a_huge_scan_is_refused_with_the_memory_it_would_take():
    """Issue 32: n_source=None on a 100k-point scan tried to allocate 40 GB."""
    net = build_surrogate("dcp", **TINY_DCP)
    registrar = Registrar(net, DiffusionConfig(), steps=1)
    with pytest.raises(ValueError, match=r"100000 source x 1024 model points: each \(N, M\) matrix "
                                         r"of the network takes 0\.4 GB .*n_source="):
        registrar(torch.zeros(100_000, 3), torch.randn(1024, 3))
    assert Registrar(net, DiffusionConfig(), steps=1, n_source=256)(
        0.05 * torch.randn(100_000, 3), 0.05 * torch.randn(1024, 3)).shape == (4, 4)


def test_nan_weights_give_misses_not_a_linalg_error():
    """Issue 32: a checkpoint with NaN weights raised LinAlgError in the SVD during eval."""
    from minireg.evaluate import evaluate

    net = build_surrogate("dcp", **TINY_DCP)
    with torch.no_grad():
        for p in net.parameters():
            p.fill_(float("nan"))
    model = torch.randn(64, 3) * 0.05
    sample = {"source": model[:32], "model": model, "H0": torch.eye(4),
              "source_centroid": torch.zeros(3)}
    with pytest.warns(UserWarning, match="non-finite"):
        result = evaluate({"nan": Registrar(net, DiffusionConfig(), steps=2)}, [sample],
                          progress=False, warmup=0)
    assert result.invalid == {"nan": 1} and result.errors["nan"]["re_deg"] == [None]


def test_every_shipped_preset_builds_its_registrar():
    cards = sorted(CHECKPOINT_DIR.rglob("*.json"))
    presets = [(card, name) for card in cards for name in json.loads(card.read_text()).get("presets", {})]
    assert presets, "no shipped card names a preset"
    for card, name in presets:
        shipped = card.relative_to(CHECKPOINT_DIR).with_suffix("").as_posix()
        entry = json.loads(card.read_text())["presets"][name]
        assert entry.get("note"), f"{shipped}: preset {name!r} says nothing of how it was chosen"
        config = Registrar.from_checkpoint(shipped, preset=name).config
        for field, value in entry.items():
            if field != "note":
                assert getattr(config, field) == value, (shipped, name, field)
