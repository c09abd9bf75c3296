import json
import subprocess
import sys

import pytest
import torch

from minireg.bop_results import bop_filename, read_bop_results
from minireg.checkpoint import CHECKPOINT_DIR
from minireg.cli import build_parser, main
from minireg.experiments import SHIPPED, shipped_methods
from minireg.inference_config import InferenceConfig
from minireg.results import EvalResult


def test_help_lists_the_commands():
    res = subprocess.run([sys.executable, "-m", "minireg.cli", "--help"], check=False,
                         capture_output=True, text=True)
    assert res.returncode == 0
    for cmd in ("train", "eval", "export", "synth"):
        assert cmd in res.stdout


def test_train_flags_default_to_the_config_dataclasses():
    """Issue 33: a default is written once, in TrainConfig / DiffusionConfig; the flags read it."""
    from dataclasses import MISSING, fields

    from minireg.diffusion import DiffusionConfig
    from minireg.train import TrainConfig

    args = build_parser().parse_args(["train"])
    compared = 0
    for cls in (TrainConfig, DiffusionConfig):
        for f in fields(cls):
            if f.default is not MISSING and hasattr(args, f.name):
                assert getattr(args, f.name) == f.default, f.name
                compared += 1
    assert compared >= 15


def test_train_flags_parse():
    args = build_parser().parse_args(["train", "--surrogate", "rpmnet", "--mode", "plain", "--T", "50",
                                      "--schedule", "linear", "--gamma-rot", "0.05"])
    assert (args.surrogate, args.mode, args.T, args.schedule, args.gamma_rot) == \
        ("rpmnet", "plain", 50, "linear", 0.05)


def test_first_step_fraction_and_init_flags(tmp_path, capsys):
    args = build_parser().parse_args(["train", "--first-step-fraction", "0.5"])
    assert args.first_step_fraction == 0.5 and args.init is None
    assert "[0, 1]" in _rejected(["train", "--first-step-fraction", "2"], capsys)
    assert "plain mode" in _rejected(["train", "--mode", "plain", "--first-step-fraction", "0.5",
                                      "--out", str(tmp_path / "run")], capsys)
    missing = str(tmp_path / "nowhere.pt")
    assert "nowhere.pt" in _rejected(["train", "--init", missing, "--out", str(tmp_path / "r")],
                                     capsys)


def test_keep_epochs_flag():
    assert build_parser().parse_args(["train", "--keep-epochs"]).keep_epochs
    assert not build_parser().parse_args(["train"]).keep_epochs


def test_repeat_object_flag(capsys):
    args = build_parser().parse_args(["train", "--repeat-object", "2=2", "--repeat-object", "3=4"])
    assert dict(args.repeat_object) == {2: 2, 3: 4}
    assert build_parser().parse_args(["train"]).repeat_object is None
    for bad in ("2", "2=0", "frog=2", "2=x"):
        assert "OBJ=K" in _rejected(["train", "--repeat-object", bad], capsys)


def test_starts_flag(capsys):
    assert build_parser().parse_args(["eval", "--starts", "12"]).starts == 12
    assert build_parser().parse_args(["eval"]).starts == 1
    assert "invalid choice" in _rejected(["eval", "--starts", "5"], capsys)
    assert "single-start" in _rejected(["eval", "--starts", "12", "--update-cards"], capsys)


def test_steps_flag(capsys):
    assert build_parser().parse_args(["eval", "--steps", "10"]).steps == 10
    assert build_parser().parse_args(["eval"]).steps is None
    assert "integer >= 1" in _rejected(["eval", "--steps", "0"], capsys)
    assert "without --steps" in _rejected(["eval", "--steps", "10", "--update-cards"], capsys)


def test_inference_schedule_flag(capsys):
    assert build_parser().parse_args(["eval", "--inference-schedule", "linear"]).inference_schedule \
        == "linear"
    assert build_parser().parse_args(["eval"]).inference_schedule is None
    assert "invalid choice" in _rejected(["eval", "--inference-schedule", "sigmoid"], capsys)
    assert "without --inference-schedule" in _rejected(
        ["eval", "--inference-schedule", "cosine", "--update-cards"], capsys)


def _rejected(argv, capsys):
    """Run ``main(argv)``, which must stop in flag validation; return its stderr (with the
    message of a ``SystemExit("...")``, which Python prints to stderr on exit)."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code not in (0, None), err
    if isinstance(exc.value.code, str):
        err += exc.value.code + "\n"
    assert "Traceback" not in err
    return err


def test_real_dataset_without_root_says_how_to_get_it(capsys, monkeypatch):
    from dataclasses import replace

    from minireg.data import datasets

    monkeypatch.setitem(datasets.DATASETS, "lm", replace(datasets.DATASETS["lm"], render=None))
    err = _rejected(["eval", "--dataset", "lm", "--no-baselines"], capsys)  # a dataset without render
    assert "argument --root:" in err and "download_bop.py --dataset lm" in err


@pytest.mark.skipif(not all((CHECKPOINT_DIR / f"{c}.pt").exists() for c in SHIPPED.values()),
                    reason="checkpoints not shipped")
def test_eval_runs_shipped_checkpoints_on_synth(capsys, tmp_path):
    assert main(["eval", "--limit", "3", "--no-baselines", "--quiet",
                 "--bop-results", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    for row in SHIPPED:
        assert f"| {row} " in out
        rows = read_bop_results(tmp_path / bop_filename(row, "synth"))
        assert len(rows) == 3 and all(r["R"].shape == (3, 3) for r in rows)
    for plain in ("DCP", "RPMNet"):  # each Diff- row against its plain row, on the same pairs
        assert f"Diff-{plain} vs {plain}, 95% paired-bootstrap interval: 5 deg " in out


@pytest.mark.skipif(not (CHECKPOINT_DIR / "dcp.pt").exists(), reason="checkpoints not shipped")
def test_eval_batch_size_times_learned_methods_per_batch(capsys):
    assert main(["eval", "--limit", "4", "--no-baselines", "--quiet", "--methods", "DCP",
                 "--batch-size", "2"]) == 0
    out = capsys.readouterr().out
    assert "| DCP " in out and "DCP ran 2 pairs per call (throughput)" in out


@pytest.mark.skipif(not (CHECKPOINT_DIR / "dcp.pt").exists(), reason="checkpoints not shipped")
def test_eval_refine_adds_an_icp_row_per_learned_row(capsys):
    from minireg.baselines import open3d_available

    if not open3d_available():
        pytest.skip("Open3D not installed")
    assert main(["eval", "--limit", "2", "--no-baselines", "--quiet", "--methods", "DCP",
                 "--refine"]) == 0
    out = capsys.readouterr().out
    assert "| DCP " in out and "| DCP + ICP " in out and "evaluating 2 methods" in out


def test_bop_results_file_takes_one_method(tmp_path, capsys):
    missing = tmp_path / "missing" / "dcp_synth-test.csv"
    err = _rejected(["eval", "--bop-results", str(missing)], capsys)
    assert "argument --bop-results: folder" in err and "does not exist" in err
    with pytest.raises(SystemExit, match="2 methods; give a folder"):
        main(["eval", "--limit", "1", "--no-baselines", "--quiet", "--methods", "DCP",
              "Diff-DCP", "--bop-results", str(tmp_path / "both_synth-test.csv")])
    assert "evaluating" not in capsys.readouterr().out  # refused before any pair was registered


# ---- bad flags: one line naming the flag, exit code 2, before any data or training --------------

BAD_FLAGS = [  # (argv, the flag, what the message must say)
    (["train", "--limit", "0"], "--limit", "an integer >= 1"),
    (["train", "--limit", "-5"], "--limit", "an integer >= 1"),
    (["eval", "--limit", "0"], "--limit", "an integer >= 1"),
    (["train", "--epochs", "0"], "--epochs", "an integer >= 1"),
    (["train", "--epochs", "1.5"], "--epochs", "an integer >= 1"),
    (["train", "--max-minutes", "0"], "--max-minutes", "a finite number > 0"),
    (["train", "--max-minutes", "inf"], "--max-minutes", "a finite number > 0"),
    (["train", "--inference-steps", "0"], "--inference-steps", "an integer >= 1"),
    (["train", "--T", "0"], "--T", "an integer >= 1"),
    (["train", "--net-kwargs", "{bad"], "--net-kwargs", "must be a JSON object"),
    (["train", "--net-kwargs", "[1,2]"], "--net-kwargs", "got a JSON list"),
    (["train", "--net-kwargs", '{"no_such_arg": 1}'], "--net-kwargs", "emb_dims"),
    (["train", "--net-kwargs", '{"emb_dims": 7}'], "--net-kwargs", "divisible"),
    (["train", "--batch-size", "-1"], "--batch-size", "an integer >= 1"),
    (["eval", "--batch-size", "0"], "--batch-size", "an integer >= 1"),
    (["train", "--gamma", "nan"], "--gamma", "a finite number > 0"),
    (["train", "--gamma", "0"], "--gamma", "a finite number > 0"),
    (["train", "--gamma-trans", "-0.1"], "--gamma-trans", "a finite number >= 0"),
    (["train", "--gamma-rot", "nan"], "--gamma-rot", "a finite number >= 0"),
    (["train", "--lr", "-0.001"], "--lr", "a finite number > 0"),
    (["train", "--lr", "nan"], "--lr", "a finite number > 0"),
    (["train", "--seed", "-1"], "--seed", "an integer >= 0"),
    (["train", "--n-source", "0"], "--n-source", "an integer >= 1"),
    (["train", "--n-model", "-3"], "--n-model", "an integer >= 1"),
    (["train", "--n-source", "100000"], "--n-source", "at most 512"),
    (["train", "--n-model", "100000"], "--n-model", "at most 1024"),
    (["train", "--split", "train_real"], "--split", "'train', 'val' and 'test'"),
    (["train", "--export", "dcp.json"], "--export", "a .pt path or a folder"),
    (["eval", "--methods", "Bogus", "DCP"], "--methods", "unknown 'Bogus'; choose from 'DCP'"),
    (["eval", "--methods"], "--methods", "expected at least one argument"),
    (["eval", "--methods", "ICP", "--no-baselines"], "--methods", "can not run with --no-baselines"),
    (["eval", "--split", "train"], "--split", "invalid choice: 'train'"),
    (["eval", "--split", "val", "--update-cards"], "--update-cards", "only with the test split"),
    (["eval", "--split", "val", "--bop-results", "."], "--bop-results", "only with the test split"),
    (["eval", "--checkpoint", "Diff-DCP"], "--checkpoint", "must be ROW=PATH"),
    (["eval", "--checkpoint", "ICP=x.pt"], "--checkpoint", "unknown row 'ICP'; choose from 'DCP'"),
    (["eval", "--checkpoint", "DCP=no_such.pt"], "--checkpoint", "no checkpoint file at no_such.pt"),
]


@pytest.mark.parametrize("argv, flag, allowed", BAD_FLAGS, ids=lambda v: " ".join(v)
                         if isinstance(v, list) else None)
def test_bad_flag_is_one_line_naming_it(argv, flag, allowed, capsys):
    err = _rejected(argv, capsys)
    assert f"argument {flag}: " in err and allowed in err
    assert err.strip().splitlines()[-1].startswith(f"minireg {argv[0]}: error: argument {flag}")


def test_chosen_checkpoint_flags_that_contradict_each_other(tmp_path, capsys):
    ckpt = tmp_path / "epoch001.pt"
    ckpt.write_bytes(b"")  # only its existence is checked before the run
    twice = ["eval", "--checkpoint", f"DCP={ckpt}", "--checkpoint", f"DCP={ckpt}"]
    assert "argument --checkpoint: row 'DCP' given more than once" in _rejected(twice, capsys)
    other = ["eval", "--methods", "Diff-DCP", "--checkpoint", f"DCP={ckpt}"]
    assert "argument --checkpoint: row 'DCP' is not among --methods" in _rejected(other, capsys)
    cards = ["eval", "--checkpoint", f"DCP={ckpt}", "--update-cards"]
    assert "argument --update-cards: the cards describe the shipped" in _rejected(cards, capsys)
    real = ["eval", "--dataset", "tudl", "--root", str(tmp_path), "--split", "val"]
    assert "argument --split: a BOP download has no val split" in _rejected(real, capsys)


@pytest.mark.skipif(not (CHECKPOINT_DIR / "dcp.pt").exists(), reason="checkpoints not shipped")
def test_eval_scores_a_chosen_checkpoint_on_val_as_the_shipped_one(tmp_path, capsys):
    common = ["eval", "--split", "val", "--limit", "2", "--no-baselines", "--quiet",
              "--methods", "DCP"]
    assert main([*common, "--out", str(tmp_path / "shipped.json")]) == 0
    shipped = capsys.readouterr().out
    path = CHECKPOINT_DIR / "dcp.pt"
    assert main([*common, "--checkpoint", f"DCP={path}", "--out", str(tmp_path / "chosen.json")]) == 0
    chosen = capsys.readouterr().out
    assert "on 2 minireg-synth val pairs" in shipped and "| minireg-synth val 5°" in shipped
    assert f"DCP: {path} (--checkpoint), not the shipped checkpoint" in chosen
    errors = [EvalResult.from_json(tmp_path / f).values("DCP", "re_deg") for f in
              ("shipped.json", "chosen.json")]
    assert torch.equal(*errors)
    with pytest.raises(SystemExit, match="holds RPMNet weights, not the DCP row's DCP"):
        main([*common, "--checkpoint", f"DCP={CHECKPOINT_DIR / 'rpmnet.pt'}"])


def test_missing_root_or_data_folder_is_named(tmp_path, capsys):
    missing = str(tmp_path / "no_such_dataset")
    err = _rejected(["eval", "--dataset", "tudl", "--root", missing], capsys)
    assert f"argument --root: {missing} does not exist" in err
    err = _rejected(["train", "--data", missing], capsys)
    assert f"argument --data: {missing} does not exist" in err
    err = _rejected(["eval", "--root", str(tmp_path)], capsys)  # synth takes no --root
    assert "argument --root: only for --dataset tudl/lm/lmo" in err


def test_out_in_a_missing_folder_is_caught_before_the_run(tmp_path, capsys):
    out = tmp_path / "missing" / "results.json"
    err = _rejected(["eval", "--out", str(out)], capsys)
    assert f"argument --out: folder {out.parent} does not exist" in err
    err = _rejected(["eval", "--out", str(tmp_path)], capsys)
    assert "argument --out: " in err and "is a folder" in err
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    err = _rejected(["train", "--out", str(a_file / "run")], capsys)
    assert f"argument --out: {a_file} is a file, not a folder" in err
    err = _rejected(["train", "--export", str(a_file / "ckpt.pt")], capsys)
    assert f"argument --export: {a_file} is a file, not a folder" in err


def test_unreadable_bop_folder_is_one_line_naming_the_flag(tmp_path, capsys):
    err = _rejected(["eval", "--dataset", "tudl", "--root", str(tmp_path), "--no-baselines"],
                    capsys)
    assert f"--root {tmp_path}: missing BOP file" in err and "models_info.json" in err


def _no_pairs(monkeypatch):
    """``build_pairs`` that finds nothing usable, as on a dataset whose every depth is missing."""
    from minireg.data import datasets, pair_config

    def build_pairs(root, *args, n_source=512, n_model=1024, **kwargs):
        report = pair_config.PairReport()
        report.count("missing_depth", "test scene 1 image 0 instance 0 (obj 1): missing image")
        return pair_config.PairSet([], report, {})

    monkeypatch.setattr(datasets, "build_pairs", build_pairs)


def test_every_pair_skipped_prints_the_report_and_exits(tmp_path, monkeypatch, capsys):
    _no_pairs(monkeypatch)
    err = _rejected(["eval", "--dataset", "tudl", "--root", str(tmp_path), "--no-baselines"],
                    capsys)
    assert "skipped missing_depth: 1" in err  # str(PairReport): what was skipped and why
    assert f"no usable pairs in --root {tmp_path} split test" in err
    err = _rejected(["train", "--data", str(tmp_path), "--epochs", "1"], capsys)
    assert f"no usable pairs in --data {tmp_path} split train_real" in err


def test_eval_without_root_renders_the_datasets_test_split(capsys, bop_models):
    assert main(["eval", "--dataset", "tudl", "--limit", "2", "--methods", "ICP", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "2 TUD-L (render) test pairs" in out and "| ICP " in out


def test_eval_without_root_or_models_says_what_to_set(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MINIREG_BOP_MODELS", str(tmp_path / "none"))
    monkeypatch.setenv("MINIREG_DATA_DIR", str(tmp_path))
    err = _rejected(["eval", "--dataset", "lmo"], capsys)
    assert "argument --root: without --root, --dataset lmo renders its test split" in err


def test_train_records_its_provenance_and_export_writes_a_kept_epoch(tmp_path, capsys,
                                                                     tiny_bop_seed3):
    from minireg.checkpoint import load_checkpoint

    run, dest = tmp_path / "run", tmp_path / "picked.pt"
    tiny = '{"k": 8, "edge_channels": [8], "emb_dims": 8, "heads": 1, "ff_dims": 8}'
    argv = ["train", "--data", str(tiny_bop_seed3), "--split", "train_synt", "--epochs", "2",
            "--batch-size", "2", "--n-source", "32", "--n-model", "64", "--net-kwargs", tiny,
            "--keep-epochs", "--out", str(run)]
    assert main(argv) == 0
    assert main(["export", str(run / "epoch001.pt"), str(dest)]) == 0
    assert "1 complete epochs + 0 batches" in capsys.readouterr().out
    net, _, card = load_checkpoint(dest)
    assert card["exported_from"] == {"file": str(run / "epoch001.pt"), "epoch": 1, "batch": 0}
    assert card["data"]["dataset"] == str(tiny_bop_seed3) and card["data"]["split"] == "train_synt"
    assert card["points"] == {"n_source": 32, "n_model": 64}
    assert card["command"].startswith("minireg train --data ") and "--keep-epochs" in card["command"]
    assert card["epochs_completed"] == 1
    kept, _, kept_card = load_checkpoint(run / "epoch001.pt")
    kept_inference = InferenceConfig.from_card(kept_card)  # a run state: as it trained
    assert kept_inference == InferenceConfig.from_card(card)
    assert (kept_inference.n_source, kept_inference.n_model) == (32, 64)
    for name, value in kept.state_dict().items():
        assert torch.equal(net.state_dict()[name], value), name
    scaled = tmp_path / "scaled.pt"  # a weightless option chosen after training
    assert main(["export", str(run / "epoch001.pt"), str(scaled), "--net-options",
                 '{"model_radius": 0.1}']) == 0
    assert 'with net options {"model_radius": 0.1}' in capsys.readouterr().out
    net2, _, card2 = load_checkpoint(scaled)
    assert net2.model_radius == 0.1 and card2["net_options"] == {"model_radius": 0.1}
    assert card2["net_config"] == {**card["net_config"], "model_radius": 0.1}
    assert all(torch.equal(net2.state_dict()[k], v) for k, v in net.state_dict().items())
    err = _rejected(["export", str(run / "epoch001.pt"), str(tmp_path / "other.pt"),
                     "--net-options", '{"emb_dims": 16}'], capsys)
    assert "DCP.with_options: ['emb_dims'] not among its weightless options" in err
    paced = tmp_path / "paced.pt"  # an inference schedule chosen after training
    assert main(["export", str(run / "epoch001.pt"), str(paced), "--inference-schedule",
                 "linear"]) == 0
    assert "with a linear inference schedule" in capsys.readouterr().out
    card3 = load_checkpoint(paced)[2]
    assert card3["inference"]["schedule"] == "linear" and "chosen on val" in card3["inference"]["note"]
    methods, _ = shipped_methods(["Diff-DCP"], checkpoints={"Diff-DCP": paced})
    assert methods["Diff-DCP"].schedule.name == "linear5"
    assert "invalid choice" in _rejected(["export", str(run / "epoch001.pt"), str(paced),
                                          "--inference-schedule", "sigmoid"], capsys)


def test_export_names_a_missing_file_or_a_file_that_is_no_run_state(tmp_path, capsys):
    missing = tmp_path / "nowhere.pt"
    assert f"argument run_state: no file at {missing}" in \
        _rejected(["export", str(missing), str(tmp_path / "out.pt")], capsys)
    assert "argument dest: a .pt path or a folder" in \
        _rejected(["export", str(CHECKPOINT_DIR / "dcp.pt"), str(tmp_path / "out.json")], capsys)
    err = _rejected(["export", str(CHECKPOINT_DIR / "dcp.pt"), str(tmp_path / "out.pt")], capsys)
    assert "dcp.pt is a checkpoint, not a training run state" in err
    assert not (tmp_path / "out.pt").exists()


def test_a_resume_on_other_data_is_refused_naming_each_flag_and_one_card_per_state(
        tmp_path, capsys, tiny_bop_seed3):
    """Issue 32: a resume took changed --limit / --n-source, then wrote another card than
    `minireg export` of the same state."""
    from minireg.checkpoint import load_checkpoint

    run = tmp_path / "run"
    tiny = '{"k": 8, "edge_channels": [8], "emb_dims": 8, "heads": 1, "ff_dims": 8}'
    base = ["train", "--data", str(tiny_bop_seed3), "--split", "train_synt", "--batch-size", "2",
            "--n-model", "64", "--net-kwargs", tiny, "--out", str(run)]
    assert main([*base, "--epochs", "1", "--limit", "6", "--n-source", "32"]) == 0
    err = _rejected([*base, "--epochs", "2", "--limit", "4", "--n-source", "16", "--resume"],
                    capsys)
    assert "this run was trained on other data (--limit (pairs) 6, now 4; --n-source 32, now 16)" \
        in err
    assert "Traceback" not in err
    assert main([*base, "--epochs", "2", "--limit", "6", "--n-source", "32", "--resume",
                 "--export", str(tmp_path / "a.pt")]) == 0
    assert main(["export", str(run / "last.pt"), str(tmp_path / "b.pt")]) == 0
    a, b = (load_checkpoint(tmp_path / f)[2] for f in ("a.pt", "b.pt"))
    assert a["data"] == b["data"] and a["points"] == b["points"] == {"n_source": 32, "n_model": 64}
    assert a["command"] == b["command"]  # the command the run began with


def test_export_never_replaces_a_checkpoint_without_force_and_a_folder_is_a_folder(
        tmp_path, capsys, monkeypatch, tiny_bop_seed3):
    """Issue 32: `minireg export STATE tudl/diff-dcp` replaced the shipped checkpoint and its
    card; a bare name went into the package; a folder destination wrote a sibling file."""
    run = tmp_path / "myrun"
    tiny = '{"k": 8, "edge_channels": [8], "emb_dims": 8, "heads": 1, "ff_dims": 8}'
    assert main(["train", "--data", str(tiny_bop_seed3), "--split", "train_synt", "--epochs", "1",
                 "--batch-size", "2", "--limit", "4", "--net-kwargs", tiny, "--out", str(run)]) == 0
    shipped = CHECKPOINT_DIR / "tudl" / "diff-dcp.pt"
    before = shipped.read_bytes()
    err = _rejected(["export", str(run / "last.pt"), str(shipped)], capsys)
    assert f"argument dest: {shipped} exists (a checkpoint or its card); --force replaces it" in err
    assert shipped.read_bytes() == before
    folder = tmp_path / "out"
    folder.mkdir()
    assert main(["export", str(run / "last.pt"), str(folder)]) == 0
    assert (folder / "myrun.pt").is_file() and (folder / "myrun.json").is_file()
    monkeypatch.chdir(tmp_path)  # a bare name is a folder, here: tmp_path/tudl/diff-dcp-mine/myrun.pt
    assert main(["export", str(run / "last.pt"), "tudl/diff-dcp-mine"]) == 0
    assert (tmp_path / "tudl" / "diff-dcp-mine" / "myrun.pt").is_file()
    assert not (CHECKPOINT_DIR / "tudl" / "diff-dcp-mine.pt").exists()
    err = _rejected(["export", str(run / "last.pt"), str(folder / "myrun.pt")], capsys)
    assert "exists" in err
    assert main(["export", str(run / "last.pt"), str(folder / "myrun.pt"), "--force"]) == 0


def test_a_folder_of_another_dataset_is_refused_before_anything_runs(tmp_path, capsys):
    """Issue 32: --dataset tudl --root <an LM-O folder> scored LM-O with the TUD-L checkpoints,
    labelled it TUD-L and wrote *_tudl-test.csv with LM-O object ids."""
    from minireg.data.datasets import LM_DIAMETERS_MM, TUDL_DIAMETERS_MM

    lmo = tmp_path / "lmo"
    (lmo / "models").mkdir(parents=True)
    info = {str(o): {"diameter": d} for o, d in LM_DIAMETERS_MM.items()}
    (lmo / "models" / "models_info.json").write_text(json.dumps(info))
    err = _rejected(["eval", "--dataset", "tudl", "--root", str(lmo), "--methods", "ICP"], capsys)
    assert f"argument --root: {lmo} is not TUD-L: objects [1, 2, 3, 4, 5" in err
    tudl = tmp_path / "tudl"
    (tudl / "models").mkdir(parents=True)
    info = {str(o): {"diameter": d} for o, d in TUDL_DIAMETERS_MM.items()}
    (tudl / "models" / "models_info.json").write_text(json.dumps(info))
    err = _rejected(["eval", "--dataset", "lmo", "--root", str(tudl)], capsys)
    assert "is not Occluded-LINEMOD: objects [1, 2, 3]" in err


def test_eval_reports_skipped_targets_and_keeps_them_in_the_result(tmp_path, monkeypatch, capsys,
                                                                   tiny_bop_seed11):
    """Issue 32: eval dropped unusable targets and said only 'evaluating ... on 11 pairs'."""
    from minireg.data import datasets, pairs
    from minireg.results import EvalResult

    real = pairs.build_pairs

    def build_pairs(root, *args, **kwargs):
        found = real(tiny_bop_seed11, split="test", targets=None)
        found.report.count("bad_intrinsics", "test scene 1 image 9: cam_K has NaN")
        return found

    monkeypatch.setattr(datasets, "build_pairs", build_pairs)
    out = tmp_path / "r.json"
    assert main(["eval", "--dataset", "tudl", "--root", str(tmp_path), "--methods", "DCP",
                 "--no-baselines", "--quiet", "--limit", "3", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "bad_intrinsics: 1" in captured.err and "1 targets of --root" in captured.err
    assert "fractions over the 3 pairs evaluated;" in captured.out
    assert EvalResult.from_json(out).skipped == {
        "bad_intrinsics": {"count": 1, "examples": ["test scene 1 image 9: cam_K has NaN"]}}


@pytest.mark.parametrize("argv, flag, says", [
    (["eval", "--bop-results", "res.csv"], "--bop-results", "only files named METHOD_DATASET-SPLIT"),
    (["eval", "--out", "/proc/r.json"], "--out", "folder /proc is not writable"),
    (["train", "--net-kwargs", '{"k": 40}', "--n-source", "32"], "--net-kwargs",
     "k = 40 neighbours, more than the 32 points"),
])
def test_issue32_destinations_and_sizes_are_checked_before_any_work(argv, flag, says, capsys):
    err = _rejected(argv, capsys)
    assert f"argument {flag}: " in err and says in err


def test_bop_results_at_an_existing_file_says_it_is_a_file(tmp_path, capsys):
    existing = tmp_path / "results"
    existing.write_text("x")
    err = _rejected(["eval", "--bop-results", str(existing)], capsys)
    assert f"folder {existing} is a file, not a folder" in err


def test_the_top_level_help_is_plain_text(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "``" not in capsys.readouterr().out


def test_init_from_another_network_is_refused_before_the_data_loads(tmp_path, capsys):
    err = _rejected(["train", "--surrogate", "rpmnet", "--init", str(CHECKPOINT_DIR / "dcp.pt"),
                     "--out", str(tmp_path / "run")], capsys)
    assert "argument --init: init " in err and "holds dcp(" in err and "this run trains rpmnet" in err
    bad = tmp_path / "bad.pt"
    bad.write_text("not a checkpoint")
    err = _rejected(["train", "--init", str(bad), "--out", str(tmp_path / "run")], capsys)
    assert "argument --init: init " in err and "cannot be read" in err


def test_read_only_destinations_are_found_before_training(tmp_path, capsys):
    err = _rejected(["train", "--out", "/proc/run"], capsys)
    assert "argument --out: folder /proc is not writable" in err
    err = _rejected(["train", "--export", "/proc/x.pt", "--out", str(tmp_path / "r")], capsys)
    assert "argument --export: folder /proc is not writable" in err


def test_a_full_disk_during_a_command_ends_in_one_line(monkeypatch, capsys):
    """Issue 32: a save on a full disk ended in a traceback from torch's zip writer."""
    from minireg import cli

    def full(args):
        raise OSError(28, "no space left on the device writing runs/x/last.pt (nothing written)")

    monkeypatch.setitem(cli.COMMANDS, "synth", full)
    err = _rejected(["synth"], capsys)
    assert "minireg synth: error: no space left on the device writing runs/x/last.pt" in err


def test_train_settings_are_checked_by_their_dataclasses(monkeypatch, capsys, tmp_path):
    """Issue 33: a check of the settings is written once, in TrainConfig; the flags' check runs it
    and reports it as a usage error, before any data is built."""
    from minireg.nets.rpmnet import RPMNet

    monkeypatch.setattr(RPMNet, "returns_matches", False)
    err = _rejected(["train", "--surrogate", "rpmnet", "--match-weight", "0.1", "--out",
                     str(tmp_path / "run")], capsys)
    assert "train: match_weight needs soft correspondences, which 'rpmnet' does not return" in err
