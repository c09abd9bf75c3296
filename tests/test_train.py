import json
import math
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from minireg.checkpoint import CHECKPOINT_DIR, load_checkpoint, save_checkpoint
from minireg.diffusion import DiffusionConfig
from minireg.experiments import shipped_methods
from minireg.inference import Registrar
from minireg.inference_config import InferenceConfig
from minireg.lie import transform_points
from minireg.lie_sampling import random_se3
from minireg.losses import surrogate_l1_loss
from minireg.nets import RPMNet, build_surrogate
from minireg.schedules import cosine_schedule
from minireg.train import (
    TrainConfig,
    _loss,
    _predict,
    collate,
    distinct_models,
    draw_t,
    load_init_weights,
    train,
    training_inputs,
)

TINY_DCP = {"k": 8, "edge_channels": [16, 16], "emb_dims": 16, "heads": 2, "ff_dims": 32}


def _samples(n, n_points=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        model = 0.05 * torch.randn(n_points, 3, generator=g) * torch.tensor([2.0, 1.0, 0.5])
        H0 = random_se3(1, trans_scale=0.02, generator=g)[0]
        out.append({"source": transform_points(torch.linalg.inv(H0), model), "model": model, "H0": H0})
    return out


def test_training_inputs_follow_alg1():
    batch = collate(_samples(4))
    schedule = cosine_schedule(200)
    X, target = training_inputs(batch, TrainConfig(mode="plain"), schedule)
    assert X is batch["source"] and target is batch["H0"]
    X_t, target = training_inputs(batch, TrainConfig(mode="diffaug"), schedule,
                                  torch.Generator().manual_seed(0))
    # The target H_{t->0} maps X_t back onto the model exactly as H0 maps X.
    torch.testing.assert_close(transform_points(target, X_t), batch["model"], atol=1e-5, rtol=0)


def test_bad_mode_is_rejected():
    with pytest.raises(ValueError, match="mode"):
        TrainConfig(mode="magic")


def test_train_logs_checkpoints_and_resumes(tmp_path):
    cfg = TrainConfig(surrogate="dcp", mode="diffusion", epochs=2, batch_size=4, net_kwargs=TINY_DCP)
    _, log = train(cfg, _samples(8), out_dir=tmp_path, progress=False, device="cpu")
    assert len(log["epochs"]) == 2 and (tmp_path / "last.pt").exists()
    saved = json.loads((tmp_path / "log.json").read_text())
    assert saved["epochs"][-1]["epoch"] == 2 and saved["config"]["mode"] == "diffusion"
    cfg3 = TrainConfig(surrogate="dcp", mode="diffusion", epochs=3, batch_size=4, net_kwargs=TINY_DCP)
    _, log3 = train(cfg3, _samples(8), out_dir=tmp_path, resume=True, progress=False, device="cpu")
    assert [e["epoch"] for e in log3["epochs"]] == [1, 2, 3]  # resumed, not restarted
    # the log holds the config that ran last, and what the resume changed
    assert log3["config"]["epochs"] == 3
    assert log3["resumes"] == [{"epoch": 2, "batch": 0, "changed": {"epochs": [2, 3]}}]


def test_a_resume_with_another_network_or_loss_is_refused_naming_the_fields(tmp_path):
    cfg = TrainConfig(surrogate="dcp", mode="diffusion", epochs=1, batch_size=4, net_kwargs=TINY_DCP)
    train(cfg, _samples(8), out_dir=tmp_path, progress=False, device="cpu")
    other = TrainConfig(surrogate="dcp", mode="diffusion", epochs=2, batch_size=4, lr=1e-4,
                        net_kwargs=TINY_DCP, first_step_fraction=0.5)
    with pytest.raises(ValueError, match=r"last\.pt: this run was trained with other "
                                         r"first_step_fraction, lr \(first_step_fraction: 0\.0, "
                                         r"now 0\.5, lr: 0\.001, now 0\.0001\)"):
        train(other, _samples(8), out_dir=tmp_path, resume=True, progress=False, device="cpu")
    # a log written before a field existed counts it as its default: such runs still resume
    state = torch.load(tmp_path / "last.pt", weights_only=False)
    del state["log"]["config"]["first_step_fraction"]
    torch.save(state, tmp_path / "last.pt")
    _, log = train(TrainConfig(surrogate="dcp", mode="diffusion", epochs=2, batch_size=4,
                               net_kwargs=TINY_DCP), _samples(8), out_dir=tmp_path, resume=True,
                   progress=False, device="cpu")
    assert log["resumes"] == [{"epoch": 1, "batch": 0, "changed": {"epochs": [1, 2]}}]
    assert log["config"]["first_step_fraction"] == 0.0


def _object_samples(n, n_objects=2, seed=0):
    """Pairs of ``n_objects`` objects (``obj_id`` 1, 2, ...), each pair with its own pose."""
    g = torch.Generator().manual_seed(seed)
    models = [0.05 * torch.randn(64, 3, generator=g) * torch.tensor([2.0, 1.0, 0.5])
              for _ in range(n_objects)]
    out = []
    for i in range(n):
        H0 = random_se3(1, trans_scale=0.02, generator=g)[0]
        model = models[i % n_objects]
        out.append({"source": transform_points(torch.linalg.inv(H0), model), "model": model,
                    "H0": H0, "obj_id": i % n_objects + 1})
    return out


def _weights(net):
    return torch.cat([p.detach().flatten() for p in net.parameters()])


@pytest.mark.parametrize("name", ["dcp", "rpmnet"])
def test_shared_model_encoding_gives_the_same_loss_and_gradients(name):
    """One model encoding per object and batch: the same loss and gradients as one per pair."""
    kwargs = TINY_DCP if name == "dcp" else {"k": 8, "feat_dim": 8, "annealing_channels": [8, 16]}
    batch = collate(_object_samples(6))
    models, index = distinct_models(batch)
    assert models.shape[0] == 2 and torch.equal(models[index], batch["model"])
    grads = []
    for share in (False, True):
        torch.manual_seed(0)
        net = build_surrogate(name, **kwargs).train()
        loss = surrogate_l1_loss(_predict(net, net, batch, batch["source"], share)[0], batch["H0"],
                                 batch["source"])
        loss.backward()
        grads.append((loss.detach(), torch.cat([p.grad.flatten() for p in net.parameters()])))
    torch.testing.assert_close(grads[1][0], grads[0][0], atol=1e-6, rtol=0)
    torch.testing.assert_close(grads[1][1], grads[0][1], atol=1e-5, rtol=1e-4)


class _Cut(Exception):
    pass


class _CutAfter(list):
    """A dataset that fails on its ``n``-th item, like a session stopped in the middle of a run."""

    def __init__(self, samples, n):
        super().__init__(samples)
        self.n = n

    def __getitem__(self, i):
        self.n -= 1
        if self.n < 0:
            raise _Cut
        return super().__getitem__(i)


def test_a_run_cut_inside_an_epoch_resumes_where_it_was(tmp_path):
    cfg = TrainConfig(surrogate="dcp", epochs=2, batch_size=2, net_kwargs=TINY_DCP,
                      checkpoint_minutes=1e-9)  # save after every batch
    whole, _ = train(cfg, _object_samples(8), progress=False, device="cpu")
    with pytest.raises(_Cut):  # cut in the second epoch's third batch (8 + 4 items done)
        train(cfg, _CutAfter(_object_samples(8), 13), out_dir=tmp_path, progress=False,
              device="cpu")
    state = torch.load(tmp_path / "last.pt", weights_only=False)
    assert (state["epoch"], state["batch"]) == (1, 2)
    resumed, log = train(cfg, _object_samples(8), out_dir=tmp_path, resume=True, progress=False,
                         device="cpu")
    # epoch 2's first two batches, trained before the cut, were logged by the save itself
    assert [(e["epoch"], e["pairs"], e["complete"]) for e in log["epochs"]] == \
        [(1, 8, True), (2, 4, False), (2, 4, True)]
    assert all(e["loss"] is not None for e in log["epochs"])
    torch.testing.assert_close(_weights(resumed), _weights(whole), atol=1e-6, rtol=0)


def test_keep_epochs_keeps_each_complete_epoch_beside_last(tmp_path):
    cfg = TrainConfig(surrogate="dcp", epochs=2, batch_size=4, net_kwargs=TINY_DCP,
                      keep_epochs=True)
    net, _ = train(cfg, _object_samples(8), out_dir=tmp_path, progress=False, device="cpu")
    assert sorted(f.name for f in tmp_path.glob("epoch*.pt")) == ["epoch001.pt", "epoch002.pt"]
    first, last = (torch.load(tmp_path / f, weights_only=False) for f in ("epoch001.pt", "last.pt"))
    assert (first["epoch"], first["batch"]) == (1, 0)
    torch.testing.assert_close(torch.load(tmp_path / "epoch002.pt", weights_only=False)["state_dict"],
                               last["state_dict"])
    torch.testing.assert_close(last["state_dict"], net.state_dict())
    assert any(not torch.equal(first["state_dict"][k], v) for k, v in last["state_dict"].items())
    train(TrainConfig(surrogate="dcp", epochs=1, batch_size=4, net_kwargs=TINY_DCP),
          _object_samples(8), out_dir=tmp_path / "plain", progress=False, device="cpu")
    assert not list((tmp_path / "plain").glob("epoch*.pt"))  # off by default


def test_overfit_one_batch_reduces_the_loss():
    cfg = TrainConfig(surrogate="dcp", mode="plain", epochs=80, batch_size=8, lr=3e-3, net_kwargs=TINY_DCP)
    _, log = train(cfg, _samples(8, seed=1), progress=False, device="cpu")
    losses = [e["loss"] for e in log["epochs"]]
    assert min(losses[-5:]) < 0.5 * losses[0], losses[::10]


def test_checkpoint_round_trip_and_mismatch(tmp_path):
    cfg = TrainConfig(surrogate="dcp", epochs=1, batch_size=4, net_kwargs=TINY_DCP)
    net, _ = train(cfg, _samples(4), progress=False, device="cpu")
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, net, "dcp", DiffusionConfig(), {"name": "tiny"})
    net2, diffusion, card = load_checkpoint(path)
    assert card == {"name": "tiny"} and diffusion == DiffusionConfig()
    s = _samples(2)
    src, mdl = torch.stack([x["source"] for x in s]), torch.stack([x["model"] for x in s])
    with torch.no_grad():
        torch.testing.assert_close(net2(src, mdl), net(src, mdl))
    with pytest.raises(ValueError, match="emb_dims"):
        load_checkpoint(path, expect={"emb_dims": 64})
    # A registrar runs one pair or a batch and returns poses.
    reg = Registrar(net2, diffusion, steps=5)
    assert reg(src[0], mdl[0]).shape == (4, 4) and reg(src, mdl).shape == (2, 4, 4)


def test_a_card_without_inference_settings_runs_as_it_trained():
    trained = {"mode": "diffusion", "points": {"n_source": 256, "n_model": 512}}
    config = InferenceConfig.from_card(trained, DiffusionConfig(inference_steps=3))
    assert (config.steps, config.n_source, config.n_model) == (3, 256, 512)
    assert InferenceConfig.from_card({"mode": "plain"}).steps == 1  # one call
    chosen = {**trained, "inference": {"steps": 5, "n_source": 512, "n_model": 1024, "note": "val"}}
    assert InferenceConfig.from_card(chosen) == InferenceConfig(n_source=512, n_model=1024)


@pytest.mark.skipif(not (CHECKPOINT_DIR / "rpmnet.pt").exists(), reason="checkpoints not shipped")
def test_shipped_rows_use_their_cards_settings():
    methods, _ = shipped_methods(["DCP", "RPMNet"])
    for row, ckpt in (("DCP", "dcp"), ("RPMNet", "rpmnet")):
        card = json.loads((CHECKPOINT_DIR / f"{ckpt}.json").read_text())
        assert methods[row].config == InferenceConfig.from_card(card)
    assert (methods["RPMNet"].config.n_source, methods["RPMNet"].config.n_model) == (512, 1024)


def test_unknown_checkpoint_names_the_shipped_ones():
    with pytest.raises(FileNotFoundError, match="shipped checkpoints"):
        load_checkpoint("no-such-model")


WORKER = textwrap.dedent("""
    import torch
    from minireg.train import TrainConfig, train
    torch.set_num_threads(1)
    {prelude}
    cfg = TrainConfig(surrogate="dcp", epochs=2, batch_size={batch_size}, net_kwargs={net_kwargs!r},
                      max_minutes={max_minutes!r})
    train(cfg, torch.load({samples!r}), out_dir={out!r}, progress=False, device="cpu")
    # train() started the group, so it destroys it: gloo's threads left to the interpreter's
    # exit can abort the process ("terminate called without an active exception").
    assert not torch.distributed.is_initialized()
""")

#: Rank 0's clock runs an hour ahead once it has been read a few times (a slow rank, or one
#: that started later, in a real run): only rank 0 finds ``max_minutes`` passed by itself.
RANK0_CLOCK_AHEAD = textwrap.dedent("""
    import os, time, types
    import minireg.train
    if os.environ["RANK"] == "0":
        reads = [0]
        def perf_counter():
            reads[0] += 1
            return time.perf_counter() + (3600.0 if reads[0] > 6 else 0.0)
        minireg.train.time = types.SimpleNamespace(perf_counter=perf_counter)
""")


def _run_ddp(tmp_path, batch_size=4, max_minutes=None, prelude=""):
    """Train the tiny DCP on 16 pairs in two ``torchrun`` CPU processes; return rank 0's log."""
    script = tmp_path / "worker.py"
    torch.save(_samples(16), tmp_path / "samples.pt")  # the workers read the pairs, not this file
    script.write_text(WORKER.format(net_kwargs=TINY_DCP, samples=str(tmp_path / "samples.pt"),
                                    out=str(tmp_path / "run"), batch_size=batch_size,
                                    max_minutes=max_minutes, prelude=prelude))
    with socket.socket() as probe:  # a free port: a fixed one may still be held by another run
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2",
           f"--master_port={port}", str(script)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=240, env=env)
    # the workers' own error comes first in stderr, the launcher's summary last: show both
    assert res.returncode == 0, res.stderr[:3000] + "\n...\n" + res.stderr[-1500:]
    log = json.loads((tmp_path / "run" / "log.json").read_text())
    assert log["world_size"] == 2
    return log


def test_ddp_two_cpu_processes_end_with_identical_weights(tmp_path):
    log = _run_ddp(tmp_path)
    a, b = log["rank_checksums"]
    assert a == b
    # Each rank saw half of the 16 pairs per epoch (DistributedSampler).
    assert log["epochs"][0]["pairs"] == 8


def test_ddp_ranks_stop_together_when_one_rank_runs_out_of_time(tmp_path):
    """``max_minutes`` under DDP: a rank that stopped alone would leave the other waiting in the
    gradient all-reduce (a hang), so the ranks agree on the batch to stop after."""
    log = _run_ddp(tmp_path, batch_size=2, max_minutes=30.0, prelude=RANK0_CLOCK_AHEAD)
    first = log["epochs"][0]
    assert len(log["epochs"]) == 1 and not first["complete"]  # stopped inside epoch 1 of 2
    assert 0 < first["pairs"] < 8  # of its 8 pairs (4 batches of 2)
    a, b = log["rank_checksums"]
    assert a == b  # both ranks took the same optimiser steps
    state = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert (state["epoch"], state["batch"]) == (0, first["pairs"] // 2)  # resumes where it stopped


def test_the_correspondence_loss_adds_to_eq13():
    batch = collate(_object_samples(4))
    losses = []
    for weight in (0.0, 0.5):
        torch.manual_seed(0)
        net = build_surrogate("dcp", **TINY_DCP).train()
        cfg = TrainConfig(surrogate="dcp", net_kwargs=TINY_DCP, match_weight=weight, match_radius=0.05)
        losses.append(_loss(net, net, batch, batch["source"], batch["H0"], cfg, share=True))
    assert losses[1] > losses[0] > 0  # the cross-entropy of an untrained net is positive
    cfg = TrainConfig(surrogate="dcp", epochs=1, batch_size=2, net_kwargs=TINY_DCP, match_weight=0.5)
    _, log = train(cfg, _object_samples(4), progress=False, device="cpu")
    assert math.isfinite(log["epochs"][0]["loss"])


def test_the_correspondence_loss_matches_against_the_model_points_the_net_saw():
    """With shared model encodings each pair sees its object's first draw: the matching targets
    must come from that draw, not from the pair's own (differently resampled) model cloud."""
    samples = _object_samples(4)
    for s in samples[2:]:  # the second pair of each object: its own, shuffled model draw
        shuffle = torch.randperm(len(s["model"]), generator=torch.Generator().manual_seed(1))
        s["model"] = s["model"][shuffle]
    batch = collate(samples)
    torch.manual_seed(0)
    net = build_surrogate("dcp", **TINY_DCP)
    _, seen = _predict(net, net, batch, batch["source"], True, return_matches=True)
    models, index = distinct_models(batch)
    assert torch.equal(seen, models[index]) and not torch.equal(seen, batch["model"])


def test_match_weight_needs_a_surrogate_that_returns_matches(monkeypatch):
    TrainConfig(surrogate="rpmnet", match_weight=0.1)  # RPMNet returns its affinities too
    monkeypatch.setattr(RPMNet, "returns_matches", False)
    with pytest.raises(ValueError, match="'rpmnet' does not return"):
        TrainConfig(surrogate="rpmnet", match_weight=0.1)


def test_rpmnet_returns_normalised_log_matches_and_trains_with_them():
    torch.manual_seed(0)
    net = build_surrogate("rpmnet", k=8, feat_dim=8, annealing_channels=[8, 16], features="hist+xyz")
    batch = collate(_object_samples(4))
    H = net(batch["source"], batch["model"])
    H2, log_matches = net(batch["source"], batch["model"], return_matches=True)
    torch.testing.assert_close(H2, H)  # asking for the matches changes nothing else
    assert log_matches.shape == (4, 64, 64)
    torch.testing.assert_close(log_matches.logsumexp(-1), torch.zeros(4, 64))
    cfg = TrainConfig(surrogate="rpmnet", epochs=1, batch_size=2, match_weight=0.5,
                      net_kwargs={"k": 8, "feat_dim": 8, "annealing_channels": [8, 16]})
    _, log = train(cfg, _object_samples(4), progress=False, device="cpu")
    assert math.isfinite(log["epochs"][0]["loss"])


def test_a_time_limit_inside_an_epoch_saves_where_it_stopped(tmp_path):
    cfg = TrainConfig(surrogate="dcp", epochs=2, batch_size=2, net_kwargs=TINY_DCP,
                      max_minutes=1e-9)  # stops after the first batch
    train(cfg, _object_samples(8), out_dir=tmp_path, progress=False, device="cpu")
    state = torch.load(tmp_path / "last.pt", weights_only=False)
    assert (state["epoch"], state["batch"]) == (0, 1)


def test_a_time_limit_after_an_epochs_last_batch_ends_that_epoch(tmp_path, monkeypatch):
    """A stop that falls after the epoch's last batch is the epoch's end: it is logged complete,
    kept, and the resume starts the next epoch (no empty epoch with loss 0 in the log)."""
    import minireg.train as training

    reads = iter([False, True])  # the budget runs out after batch 2 of 2
    monkeypatch.setattr(training, "_time_is_up", lambda *a: next(reads))
    cfg = TrainConfig(surrogate="dcp", epochs=2, batch_size=2, net_kwargs=TINY_DCP, keep_epochs=True,
                      max_minutes=30.0)
    _, log = train(cfg, _object_samples(4), out_dir=tmp_path, progress=False, device="cpu")
    state = torch.load(tmp_path / "last.pt", weights_only=False)
    assert (state["epoch"], state["batch"]) == (1, 0) and (tmp_path / "epoch001.pt").exists()
    assert [(e["epoch"], e["pairs"], e["complete"]) for e in log["epochs"]] == [(1, 4, True)]
    monkeypatch.setattr(training, "_time_is_up", lambda *a: False)
    _, log = train(cfg, _object_samples(4), out_dir=tmp_path, resume=True, progress=False,
                   device="cpu")
    assert [(e["epoch"], e["pairs"], e["complete"]) for e in log["epochs"]] == \
        [(1, 4, True), (2, 4, True)]


def test_a_new_run_refuses_a_folder_that_holds_another_run(tmp_path):
    """Without ``resume`` a run would overwrite ``last.pt`` and leave the other run's kept
    epochs beside its own; ``resume`` continues the run that is there."""
    cfg = TrainConfig(surrogate="dcp", epochs=1, batch_size=4, net_kwargs=TINY_DCP, keep_epochs=True)
    train(cfg, _samples(4), out_dir=tmp_path, progress=False, device="cpu")
    with pytest.raises(FileExistsError, match=r"holds a run \(last\.pt\): --resume continues it"):
        train(cfg, _samples(4), out_dir=tmp_path, progress=False, device="cpu")
    (tmp_path / "last.pt").unlink()
    with pytest.raises(FileExistsError, match="holds another run's epoch001.pt"):
        train(cfg, _samples(4), out_dir=tmp_path, resume=True, progress=False, device="cpu")


def test_a_periodic_save_logs_its_part_of_the_epoch(tmp_path, monkeypatch):
    """A run killed after a mid-epoch periodic save resumes from a state whose log already counts
    the saved batches (they are in the weights): the resume logs only the rest."""
    import minireg.train as training

    class Killed(Exception):
        pass

    inputs, calls = training.training_inputs, []

    def killed_in_batch_3(*args):
        calls.append(1)
        if len(calls) == 3:
            raise Killed
        return inputs(*args)

    samples = _object_samples(8)  # 4 batches of 2 per epoch
    saving = TrainConfig(surrogate="dcp", epochs=2, batch_size=2, net_kwargs=TINY_DCP,
                         checkpoint_minutes=1e-9)
    monkeypatch.setattr(training, "training_inputs", killed_in_batch_3)
    with pytest.raises(Killed):
        train(saving, samples, out_dir=tmp_path, progress=False, device="cpu")
    state = torch.load(tmp_path / "last.pt", weights_only=False)
    assert (state["epoch"], state["batch"]) == (0, 2)
    assert [(e["pairs"], e["complete"]) for e in state["log"]["epochs"]] == [(4, False)]
    assert json.loads((tmp_path / "log.json").read_text()) == state["log"]
    monkeypatch.setattr(training, "training_inputs", inputs)
    _, log = train(saving, samples, out_dir=tmp_path, resume=True, progress=False, device="cpu")
    assert [(e["epoch"], e["pairs"], e["complete"]) for e in log["epochs"]] == \
        [(1, 4, False), (1, 4, True), (2, 8, True)]


def test_a_stop_then_a_periodic_save_then_a_kill_logs_every_batch_once(tmp_path, monkeypatch):
    """Stopped after batch 1, resumed with a save after every batch, killed in batch 4: batches
    2-3 are in the weights of the last save, and the next resume logs them (once)."""
    import minireg.train as training

    samples = _object_samples(8)  # 4 batches of 2 per epoch
    cfg = TrainConfig(surrogate="dcp", epochs=2, batch_size=2, net_kwargs=TINY_DCP,
                      max_minutes=1e-9)  # stops after the first batch
    train(cfg, samples, out_dir=tmp_path, progress=False, device="cpu")

    class Killed(Exception):
        pass

    inputs, calls = training.training_inputs, []

    def killed_in_batch_4(*args):
        calls.append(1)
        if len(calls) == 3:  # batches 2 and 3 ran and were saved
            raise Killed
        return inputs(*args)

    monkeypatch.setattr(training, "training_inputs", killed_in_batch_4)
    saving = TrainConfig(surrogate="dcp", epochs=2, batch_size=2, net_kwargs=TINY_DCP,
                         checkpoint_minutes=1e-9)
    with pytest.raises(Killed):
        train(saving, samples, out_dir=tmp_path, resume=True, progress=False, device="cpu")
    state = torch.load(tmp_path / "last.pt", weights_only=False)
    assert (state["epoch"], state["batch"]) == (0, 3)
    assert [e["pairs"] for e in state["log"]["epochs"]] == [2, 4]  # the stop's batch, then 2-3
    monkeypatch.setattr(training, "training_inputs", inputs)
    _, log = train(saving, samples, out_dir=tmp_path, resume=True, progress=False, device="cpu")
    assert sum(e["pairs"] for e in log["epochs"]) == 2 * len(samples)  # every pair twice


def test_share_models_names_the_missing_obj_id():
    samples = _object_samples(4)
    del samples[1]["obj_id"]
    cfg = TrainConfig(surrogate="dcp", epochs=1, batch_size=2, net_kwargs=TINY_DCP, share_models=True)
    with pytest.raises(ValueError, match="share_models: every training sample needs an 'obj_id'"):
        train(cfg, samples, progress=False, device="cpu")


def test_a_mid_epoch_state_resumes_only_with_its_number_of_processes(tmp_path):
    cfg = TrainConfig(surrogate="dcp", epochs=2, batch_size=2, net_kwargs=TINY_DCP,
                      max_minutes=1e-9)  # stops after the first batch
    train(cfg, _object_samples(8), out_dir=tmp_path, progress=False, device="cpu")
    state = torch.load(tmp_path / "last.pt", weights_only=False)
    state["log"]["world_size"] = 2  # as if two DDP processes had saved it
    torch.save(state, tmp_path / "last.pt")
    with pytest.raises(ValueError, match=r"saved inside epoch 1 by 2 process\(es\); resume it "
                                         r"with 2 \(this run has 1\)"):
        train(cfg, _object_samples(8), out_dir=tmp_path, resume=True, progress=False, device="cpu")


def test_noise_streams_per_rank_and_resume_point():
    from minireg.training_run import noise_generator

    def draws(*args):
        return torch.rand(5, generator=noise_generator(*args)).tolist()

    first = draws(0, 0, 1)
    assert draws(0, 0, 1) == first  # seeded
    single = noise_generator(0, 0, 1)
    single.manual_seed(7)
    assert draws(0, 0, 1, single.get_state(), 3, 4) == torch.rand(5, generator=single).tolist()
    ddp = [draws(0, rank, 2) for rank in (0, 1)] + [draws(0, rank, 2, None, 1, 0) for rank in (0, 1)]
    assert ddp[0] == first and len({tuple(d) for d in ddp}) == 4  # no rank repeats its start


def test_first_step_fraction_draws_t_equal_to_T_that_often():
    g = torch.Generator().manual_seed(0)
    assert set(draw_t(4000, 200, 0.0, g).unique().tolist()) <= set(range(1, 201))  # Alg. 1
    assert (draw_t(50, 200, 1.0, g) == 200).all()
    share = (draw_t(4000, 200, 0.5, g) == 200).float().mean().item()
    assert abs(share - (0.5 + 0.5 / 200)) < 0.03  # t = T directly, or drawn uniformly as T
    with pytest.raises(ValueError, match="first_step_fraction"):
        TrainConfig(first_step_fraction=1.5)


def test_first_step_fraction_one_gives_the_first_reverse_step_input():
    """At t = T the cosine schedule keeps almost none of H_0: X_T is the scan moved by noise only."""
    batch = collate(_samples(8))
    cfg = TrainConfig(mode="diffusion", first_step_fraction=1.0,
                      diffusion=DiffusionConfig(gamma=1e-6))
    X_t, target = training_inputs(batch, cfg, cosine_schedule(200), torch.Generator().manual_seed(0))
    # sqrt(abar_T) = 2.5e-4 of the pose is left, under a millimetre here
    torch.testing.assert_close(X_t, batch["source"], atol=1e-3, rtol=0)
    torch.testing.assert_close(target, batch["H0"], atol=1e-3, rtol=0)


def test_init_starts_from_a_checkpoint_and_rejects_another_config(tmp_path):
    cfg = TrainConfig(surrogate="dcp", mode="diffusion", epochs=1, batch_size=4, net_kwargs=TINY_DCP)
    net, _ = train(cfg, _samples(8), out_dir=tmp_path / "a", progress=False, device="cpu")
    path = tmp_path / "a.pt"
    save_checkpoint(path, net, "dcp", cfg.diffusion, {"name": "a"})
    fresh = build_surrogate("dcp", **TINY_DCP)
    load_init_weights(fresh, "dcp", path)
    torch.testing.assert_close(_weights(fresh), _weights(net))
    from_state = build_surrogate("dcp", **TINY_DCP)  # a run state reads the same way
    load_init_weights(from_state, "dcp", tmp_path / "a" / "last.pt")
    torch.testing.assert_close(_weights(from_state), _weights(net))
    (tmp_path / "notes.pt").write_text("not a checkpoint")
    with pytest.raises(ValueError, match=r"init .*notes\.pt.*cannot be read"):
        load_init_weights(from_state, "dcp", tmp_path / "notes.pt")
    zero = TrainConfig(surrogate="dcp", mode="diffusion", epochs=0, net_kwargs=TINY_DCP, init=str(path))
    started, _ = train(zero, _samples(8), progress=False, device="cpu")
    torch.testing.assert_close(_weights(started), _weights(net))  # no epoch: the init weights
    other = build_surrogate("dcp", **{**TINY_DCP, "emb_dims": 32})
    with pytest.raises(ValueError, match="a.pt"):
        load_init_weights(other, "dcp", path)
    with pytest.raises(ValueError, match="rpmnet"):
        load_init_weights(build_surrogate("rpmnet", k=8), "rpmnet", path)
    # an option that changes no weight may differ (here how the inputs are scaled)
    rescaled = build_surrogate("dcp", **{**TINY_DCP, "model_radius": 0.1})
    load_init_weights(rescaled, "dcp", path)
    torch.testing.assert_close(_weights(rescaled), _weights(net))
    assert rescaled.config()["model_radius"] == 0.1


def test_a_run_state_loads_as_a_checkpoint_of_its_weights(tmp_path):
    cfg = TrainConfig(surrogate="dcp", epochs=2, batch_size=4, net_kwargs=TINY_DCP,
                      diffusion=DiffusionConfig(inference_steps=3), keep_epochs=True)
    net, log = train(cfg, _object_samples(8), out_dir=tmp_path, progress=False, device="cpu")
    assert isinstance(log["torch"], str) and type(log["torch"]) is str  # plain data in the state
    first = torch.load(tmp_path / "epoch001.pt", weights_only=False)
    loaded, diffusion, card = load_checkpoint(tmp_path / "epoch001.pt")
    assert diffusion == cfg.diffusion and loaded.config() == net.config()
    assert {k: card["run_state"][k] for k in ("file", "epoch", "batch")} == \
        {"file": "epoch001.pt", "epoch": 1, "batch": 0}
    assert card["run_state"]["log"]["epochs"] == first["log"]["epochs"]
    for name, value in first["state_dict"].items():
        assert torch.equal(loaded.state_dict()[name], value), name
    del first["log"]["config"]
    torch.save(first, tmp_path / "no_config.pt")
    with pytest.raises(ValueError, match=r"no_config\.pt is a training run state whose log has no"):
        load_checkpoint(tmp_path / "no_config.pt")


# --- issue 32: a hostile or damaged run folder ----------------------------------------------------

def test_resume_refuses_a_hostile_last_pt_without_running_it(tmp_path, hostile):
    cfg = TrainConfig(surrogate="dcp", epochs=1, batch_size=4, net_kwargs=TINY_DCP)
    train(cfg, _samples(8), out_dir=tmp_path, progress=False, device="cpu")
    state = torch.load(tmp_path / "last.pt", weights_only=True)
    state["log"]["payload"], marker = hostile
    torch.save(state, tmp_path / "last.pt")
    cfg2 = TrainConfig(surrogate="dcp", epochs=2, batch_size=4, net_kwargs=TINY_DCP)
    with pytest.raises(ValueError, match=r"last\.pt cannot be read: not a torch.save file of "
                                         r"tensors and plain data .*could run code: refused"):
        train(cfg2, _samples(8), out_dir=tmp_path, resume=True, progress=False, device="cpu")
    assert not marker.exists(), "the pickle's code ran"


def test_a_kept_epoch_is_copied_atomically(tmp_path, monkeypatch):
    """A copy killed (here: failing) halfway leaves no epochNNN.pt, and no temporary file."""
    from minireg import atomic

    def half_copy(src, dst):
        Path(dst).write_bytes(Path(src).read_bytes()[:100])
        raise OSError(28, "No space left on device")

    cfg = TrainConfig(surrogate="dcp", epochs=1, batch_size=4, net_kwargs=TINY_DCP, keep_epochs=True)
    monkeypatch.setattr(atomic.shutil, "copyfile", half_copy)
    with pytest.raises(OSError, match=r"no space left on the device writing .*epoch001\.pt"):
        train(cfg, _samples(8), out_dir=tmp_path, progress=False, device="cpu")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".train.lock", "last.pt", "log.json"]


def test_resume_refuses_a_damaged_kept_epoch_naming_it(tmp_path):
    cfg = TrainConfig(surrogate="dcp", epochs=2, batch_size=4, net_kwargs=TINY_DCP, keep_epochs=True)
    train(cfg, _samples(8), out_dir=tmp_path, progress=False, device="cpu")
    kept = tmp_path / "epoch001.pt"
    kept.write_bytes(kept.read_bytes()[:1000])  # cut short, as a plain copy killed halfway left it
    cfg3 = TrainConfig(surrogate="dcp", epochs=3, batch_size=4, net_kwargs=TINY_DCP, keep_epochs=True)
    with pytest.raises(ValueError, match=r"epoch001\.pt cannot be read .*damaged and cannot be "
                                         r"restored \(last.pt is at epoch 2\): delete it"):
        train(cfg3, _samples(8), out_dir=tmp_path, resume=True, progress=False, device="cpu")
    kept.unlink()
    _, log = train(cfg3, _samples(8), out_dir=tmp_path, resume=True, progress=False, device="cpu")
    assert log["epochs"][-1]["epoch"] == 3


def test_a_second_training_into_the_same_folder_is_refused_at_once(tmp_path):
    """Issue 32: two trainings into one --out shared last.pt's temporary and raced past the
    folder check; the second now stops at once, naming the holder."""
    from minireg.atomic import LockedError, exclusive_lock

    cfg = TrainConfig(surrogate="dcp", epochs=1, batch_size=4, net_kwargs=TINY_DCP)
    held = exclusive_lock(tmp_path / ".train.lock")  # as a running `minireg train` holds it
    refused = pytest.raises(LockedError, match=rf"{tmp_path} is in use by another process "
                                               rf"\(pid {os.getpid()}")
    with held, refused:
        train(cfg, _samples(8), out_dir=tmp_path, progress=False, device="cpu")
    assert not (tmp_path / "last.pt").exists()
    train(cfg, _samples(8), out_dir=tmp_path, progress=False, device="cpu")  # free again


def test_a_diverging_run_stops_naming_the_epoch_and_batch(tmp_path):
    """Issue 32: train --lr 1e6 crashed in the SVD with no word of the loss."""
    cfg = TrainConfig(surrogate="dcp", epochs=3, batch_size=2, lr=1e6, net_kwargs=TINY_DCP)
    with pytest.raises(FloatingPointError, match=r"the loss became nan at epoch \d+, batch \d+: "
                                                 r"training diverged \(lr 1000000.0"):
        train(cfg, _samples(8), out_dir=tmp_path, progress=False, device="cpu")


def test_a_resume_with_another_network_names_the_setting_before_loading_weights(tmp_path):
    cfg = TrainConfig(surrogate="dcp", epochs=1, batch_size=4, net_kwargs=TINY_DCP)
    train(cfg, _samples(8), out_dir=tmp_path, progress=False, device="cpu")
    other = TrainConfig(surrogate="rpmnet", epochs=2, batch_size=4)
    with pytest.raises(ValueError, match=r"trained with other .*surrogate: 'dcp', now 'rpmnet'"):
        train(other, _samples(8), out_dir=tmp_path, resume=True, progress=False, device="cpu")
