"""Tests for minireg.experiments: the Table 1 / Table 2 recipes, cards and the paired line."""

import json
import subprocess
import sys
from dataclasses import asdict

import pytest
import torch

from minireg import checkpoint, experiments, paper
from minireg.diffusion import DiffusionConfig
from minireg.inference_config import InferenceConfig
from minireg.nets import build_surrogate
from minireg.train import TrainConfig, train_config


@pytest.mark.parametrize("module, absent", [
    ("minireg.baselines", "minireg.evaluate minireg.experiments"),
    ("minireg.inference", "minireg.experiments minireg.baselines"),
    ("minireg.experiments", "minireg.baselines open3d"),  # Open3D prints a banner in Jupyter
    ("minireg.paper", "minireg.experiments minireg.inference minireg.evaluate"),  # numbers only
    ("minireg.baseline_tuning", "open3d"),  # Open3D only when a search runs
])
def test_layers_import_only_what_they_need(module, absent):
    code = f"import sys, {module}; print([m for m in {absent.split()} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "[]"


def test_missing_checkpoints_are_listed_not_dropped(tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoint, "CHECKPOINT_DIR", tmp_path)
    methods, notes = experiments.table1_methods(["DCP", "Diff-DCP"], baselines=False)
    assert methods == {} and notes == ["note: no shipped checkpoint for DCP, Diff-DCP"]


def test_chosen_checkpoints_replace_the_shipped_rows_and_must_fit_them(tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoint, "CHECKPOINT_DIR", tmp_path / "none")  # nothing shipped
    dcp = build_surrogate("dcp", k=4, edge_channels=[8], emb_dims=8, heads=1, ff_dims=8)
    checkpoint.save_checkpoint(tmp_path / "mine.pt", dcp, "dcp", DiffusionConfig(), {"name": "m"})
    methods, notes = experiments.table1_methods(["DCP", "Diff-DCP"], baselines=False,
                                                checkpoints={"Diff-DCP": tmp_path / "mine.pt"})
    assert list(methods) == ["Diff-DCP"] and notes == ["note: no shipped checkpoint for DCP"]
    assert methods["Diff-DCP"].config.steps == DiffusionConfig().inference_steps
    assert methods["Diff-DCP"].net.config() == dcp.config()
    with pytest.raises(TypeError, match=r"mine.pt holds DCP weights, not the Diff-RPMNet row's"):
        experiments.shipped_methods(checkpoints={"Diff-RPMNet": tmp_path / "mine.pt"})
    with pytest.raises(ValueError, match=r"unknown row\(s\) \['ICP'\]"):
        experiments.shipped_methods(checkpoints={"ICP": tmp_path / "mine.pt"})


def test_a_cards_preset_runs_as_its_own_row_after_the_row(tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoint, "CHECKPOINT_DIR", tmp_path)
    dcp = build_surrogate("dcp", k=4, edge_channels=[8], emb_dims=8, heads=1, ff_dims=8)
    best = {"starts": 4, "refine_iters": 5, "note": "chosen on val"}
    checkpoint.save_checkpoint(tmp_path / "tudl" / "dcp.pt", dcp, "dcp", DiffusionConfig(),
                               {"name": "tudl/dcp", "presets": {"best": best}})
    checkpoint.save_checkpoint(tmp_path / "tudl" / "diff-dcp.pt", dcp, "dcp", DiffusionConfig(),
                               {"name": "tudl/diff-dcp"})
    methods, notes = experiments.table1_methods(["DCP", "Diff-DCP"], folder="tudl",
                                                baselines=False, preset="best")
    assert list(methods) == ["DCP", "DCP (best)", "Diff-DCP"]
    assert notes == ["note: no preset 'best' in the cards of Diff-DCP"]
    config = methods["DCP (best)"].config
    assert (config.starts, config.refine_iters, config.steps) == (4, 5, 1)
    assert methods["DCP"].config.refine_iters == 0  # the row itself stays the paper's


def test_steps_set_the_reverse_steps_of_the_diff_rows_only(tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoint, "CHECKPOINT_DIR", tmp_path / "none")  # nothing shipped
    dcp = build_surrogate("dcp", k=4, edge_channels=[8], emb_dims=8, heads=1, ff_dims=8)
    checkpoint.save_checkpoint(tmp_path / "mine.pt", dcp, "dcp", DiffusionConfig(), {"name": "m"})
    chosen = {"DCP": tmp_path / "mine.pt", "Diff-DCP": tmp_path / "mine.pt"}
    default, _ = experiments.table1_methods(["DCP", "Diff-DCP"], baselines=False,
                                            checkpoints=chosen)
    assert (default["DCP"].config.steps, default["Diff-DCP"].config.steps) == (1, 5)
    methods, _ = experiments.table1_methods(["DCP", "Diff-DCP"], baselines=False,
                                            checkpoints=chosen, steps=10)
    assert (methods["DCP"].config.steps, methods["Diff-DCP"].config.steps) == (1, 10)
    assert methods["Diff-DCP"].schedule.T == 10


def test_a_card_chooses_the_diff_rows_inference_schedule_and_the_caller_may_override_it(
        tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoint, "CHECKPOINT_DIR", tmp_path / "none")  # nothing shipped
    dcp = build_surrogate("dcp", k=4, edge_channels=[8], emb_dims=8, heads=1, ff_dims=8)
    card = {"name": "m", "inference": {"schedule": "linear", "note": "chosen on val"}}
    checkpoint.save_checkpoint(tmp_path / "mine.pt", dcp, "dcp", DiffusionConfig(), card)
    chosen = {"DCP": tmp_path / "mine.pt", "Diff-DCP": tmp_path / "mine.pt"}
    methods, _ = experiments.table1_methods(["DCP", "Diff-DCP"], baselines=False,
                                            checkpoints=chosen)
    assert methods["Diff-DCP"].config.schedule == "linear"
    assert methods["Diff-DCP"].schedule.name == "linear5"
    assert methods["DCP"].config.schedule is None  # one call: no schedule to choose
    over, _ = experiments.table1_methods(["Diff-DCP"], baselines=False, checkpoints=chosen,
                                         inference_schedule="cosine")
    assert over["Diff-DCP"].schedule.name == "cosine5"
    assert InferenceConfig.from_card({"name": "no choice"}).schedule is None


def test_refine_puts_an_icp_row_after_each_learned_row(tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoint, "CHECKPOINT_DIR", tmp_path / "none")  # nothing shipped
    dcp = build_surrogate("dcp", k=4, edge_channels=[8], emb_dims=8, heads=1, ff_dims=8)
    checkpoint.save_checkpoint(tmp_path / "mine.pt", dcp, "dcp", DiffusionConfig(), {"name": "m"})
    chosen = {"DCP": tmp_path / "mine.pt", "Diff-DCP": tmp_path / "mine.pt"}
    plain, _ = experiments.table1_methods(["DCP", "Diff-DCP"], baselines=False, checkpoints=chosen)
    assert list(plain) == ["DCP", "Diff-DCP"]
    from minireg import baselines

    methods, notes = experiments.table1_methods(["DCP", "Diff-DCP"], baselines=False,
                                                checkpoints=chosen, refine=True)
    if not baselines.open3d_available():
        assert list(methods) == ["DCP", "Diff-DCP"]
        assert notes == ["note: the '+ ICP' rows (refine) skipped: Open3D is not available"]
        return
    assert list(methods) == ["DCP", "DCP + ICP", "Diff-DCP", "Diff-DCP + ICP"] and notes == []
    assert methods["Diff-DCP + ICP"].global_step is methods["Diff-DCP"]
    assert methods["Diff-DCP + ICP"].icp == "plane"


@pytest.mark.parametrize("dataset", ["synth", "tudl", "lmo"])
def test_each_dataset_runs_the_checkpoints_of_its_own_folder(dataset):
    """``minireg eval --dataset D`` passes D's folder to the rows (cli.cmd_eval); each row then holds
    that folder's network, with its card's config, points and inference schedule."""
    from minireg.data.datasets import get_dataset

    folder = get_dataset(dataset).checkpoints
    methods, missing = experiments.shipped_methods(folder=folder)
    expected = {"synth": 4, "tudl": 4, "lmo": 4}[dataset]
    assert len(methods) == expected, (folder, sorted(methods), missing)
    for row, method in methods.items():
        card = json.loads((checkpoint.CHECKPOINT_DIR / folder / f"{experiments.SHIPPED[row]}.json")
                          .read_text())
        assert method.net.config() == card["net_config"], row
        assert method.config == InferenceConfig.from_card(card), row


def test_unknown_ablation_block_is_named():
    if not (checkpoint.CHECKPOINT_DIR / "diff-dcp.pt").exists():
        pytest.skip("checkpoints not shipped")
    with pytest.raises(ValueError, match="unknown block 'nope'"):
        experiments.ablation_methods("dcp", "nope")


def test_retrained_blocks_are_dcp_only_and_name_a_missing_checkpoint(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="block 'T' retrains Diff-DCP only"):
        experiments.ablation_methods("rpmnet", "T")
    monkeypatch.setattr(checkpoint, "CHECKPOINT_DIR", tmp_path)
    with pytest.raises(FileNotFoundError, match=r"row 'Linear schedule'.*'ablation/diff-dcp-linear"):
        experiments.ablation_methods("dcp", "trained-schedule")


def test_retrained_blocks_load_their_own_schedule_and_T(tmp_path, monkeypatch):
    net = build_surrogate("dcp", k=4, edge_channels=[8], emb_dims=8, heads=1, ff_dims=8)
    for stem, diffusion in {"a": DiffusionConfig(schedule="linear", T=200),
                            "b": DiffusionConfig(schedule="cosine", T=50)}.items():
        checkpoint.save_checkpoint(tmp_path / f"{stem}.pt", net, "dcp", diffusion, {"name": stem})
    monkeypatch.setattr(checkpoint, "CHECKPOINT_DIR", tmp_path)
    monkeypatch.setitem(experiments.RETRAINED, "T", {"lin": "a", "cos50": "b"})
    methods = experiments.ablation_methods("dcp", "T")
    assert list(methods) == ["lin", "cos50"]
    assert [(m.diffusion.schedule, m.diffusion.T, m.config.steps) for m in methods.values()] == [
        ("linear", 200, 5), ("cosine", 50, 5)]


def test_paper_table2_defaults_repeat_its_starred_row():
    rows = paper.PAPER_TABLE2
    for row in ("Cosine schedule", "Deterministic infer.", "Train. steps T=200"):
        assert rows[row] == rows["DCP+DiffAug+Rev."] == {
            "TUD-L": (0.65, 0.85, 0.73, 0.94), "LINEMOD": (0.22, 0.51, 0.65, 0.82),
            "Occluded-LINEMOD": (0.10, 0.29, 0.38, 0.57)}
    for block in experiments.RETRAINED.values():
        assert set(block) <= set(rows)  # every retrained row has the paper's number beside it


class _Result:
    """The two EvalResult pieces the recipes read: methods, summaries and paired bootstraps."""

    def __init__(self, methods):
        self.methods = methods

    def summary(self, row):
        return {"re_5deg": 0.123456, "te_1cm": 0.5, "n": 3}

    def paired_bootstrap(self, a, b, name, threshold):
        return {"diff": 0.1, "low": -0.05, "high": 0.25, "only_a": 1, "only_b": 2}


def test_paired_lines_only_for_rows_that_ran_in_pairs():
    lines = experiments.paired_lines(_Result(["DCP", "Diff-DCP", "RPMNet"]))
    part = "+0.10 (-0.05..+0.25; 2 pairs gained, 1 lost)"
    assert lines == [f"Diff-DCP vs DCP, 95% paired-bootstrap interval: 5 deg {part}, 1 cm {part}"]
    assert experiments.paired_lines(_Result(["Diff-RPMNet"])) == []


def test_update_cards_writes_the_metrics_of_the_rows_that_ran(tmp_path, monkeypatch):
    monkeypatch.setattr(checkpoint, "CHECKPOINT_DIR", tmp_path)
    (tmp_path / "dcp.json").write_text(json.dumps({"name": "dcp"}))
    written = experiments.update_cards(_Result(["DCP", "ICP"]), "minireg-synth", 3)
    assert written == [tmp_path / "dcp.json"]
    card = json.loads(written[0].read_text())
    assert card == {"name": "dcp", "test_metrics": {"dataset": "minireg-synth", "split": "test",
                                                    "pairs": 3, "re_5deg": 0.1235, "te_1cm": 0.5}}


def test_exported_checkpoint_loads_with_its_card(tmp_path):
    net = build_surrogate("dcp", k=4, edge_channels=[8], emb_dims=8, heads=1, ff_dims=8)
    config = TrainConfig(surrogate="dcp", mode="diffusion", diffusion=DiffusionConfig(gamma_trans=0.02))
    log = {"config": asdict(config), "wall_s": 90.0, "threads": 1, "torch": torch.__version__,
           "epochs": [{"loss": 0.7, "pairs": 8, "complete": True},   # a resume inside epoch 2:
                      {"loss": 0.6, "pairs": 3, "complete": False},  # its first part, cut
                      {"loss": 0.5, "pairs": 5, "complete": True},   # and the rest
                      {"loss": 0.5, "pairs": 2, "complete": False}]}  # cut by --max-minutes
    data, points = {"dataset": "synth", "split": "train", "pairs": 4}, {"n_source": 8, "n_model": None}
    card = checkpoint.export_checkpoint(tmp_path / "mine.pt", net, log, data, points,
                                         "minireg train --export mine")
    assert (card["name"], card["wall_minutes"], card["final_loss"]) == ("mine", 1.5, 0.5)
    assert (card["epochs_completed"], card["pairs_seen"]) == (2, 18)
    loaded, diffusion, stored = checkpoint.load_checkpoint(tmp_path / "mine.pt")
    assert stored == card and diffusion == config.diffusion
    assert loaded.config() == net.config()
    inference = InferenceConfig.from_card(stored)
    assert (inference.steps, inference.n_source, inference.n_model) == (5, 8, None)  # as trained


def test_export_run_state_writes_the_card_of_a_run_that_ended_there(tmp_path):
    from minireg.train import train

    samples = [{"source": torch.randn(16, 3) * 0.05, "model": torch.randn(32, 3) * 0.05,
                "H0": torch.eye(4)} for _ in range(6)]
    config = TrainConfig(surrogate="dcp", epochs=1, batch_size=2, checkpoint_minutes=1e-9,
                         net_kwargs={"k": 4, "edge_channels": [8], "emb_dims": 8, "heads": 1,
                                     "ff_dims": 8})
    given = {"data": {"dataset": "mine", "split": "train", "pairs": 6},
             "points": {"n_source": None, "n_model": None}, "command": "minireg train ..."}

    class Cut(Exception):
        pass

    class CutAfter(list):  # a session that ends inside the epoch: the last save is mid-epoch
        reads = 0

        def __getitem__(self, i):
            self.reads += 1
            if self.reads > 4:  # in the third batch
                raise Cut
            return super().__getitem__(i)

    with pytest.raises(Cut):
        train(config, CutAfter(samples), out_dir=tmp_path / "run", progress=False, device="cpu")
    state = tmp_path / "run" / "last.pt"
    with pytest.raises(ValueError, match=r"last\.pt: the run's log does not record its data"):
        checkpoint.export_run_state(state, tmp_path / "a.pt")
    card = checkpoint.export_run_state(state, tmp_path / "a.pt", provenance=given)
    assert card["exported_from"] == {"file": str(state), "epoch": 0, "batch": 2}
    assert (card["epochs_completed"], card["pairs_seen"]) == (0, 4)  # 2 batches of 2
    assert {k: card[k] for k in given} == given and card["name"] == "a"
    assert checkpoint.load_checkpoint(tmp_path / "a.pt")[2] == card
    with pytest.raises(ValueError, match="'schedule' must be None or one of"):
        checkpoint.export_run_state(state, tmp_path / "s.pt", provenance=given,
                                     inference={"schedule": "sigmoid"})
    with pytest.raises(TypeError, match=r"no field\(s\) \['kind'\]"):
        checkpoint.export_run_state(state, tmp_path / "s.pt", provenance=given,
                                     inference={"kind": "linear"})
    assert not (tmp_path / "s.pt").exists()
    with pytest.raises(ValueError, match=r"dcp\.pt is a checkpoint, not a training run state"):
        checkpoint.export_run_state(checkpoint.CHECKPOINT_DIR / "dcp.pt", tmp_path / "b.pt")
    # a run given its provenance keeps it in every state
    train(config, samples, out_dir=tmp_path / "run2", progress=False, device="cpu",
          provenance=given)
    card = checkpoint.export_run_state(tmp_path / "run2" / "last.pt", tmp_path / "c.pt")
    assert card["data"] == given["data"] and card["epochs_completed"] == 1


def test_export_of_a_stopped_run_counts_its_pairs_once(tmp_path):
    """A ``max_minutes`` stop logs its part of the epoch before it saves: the card's pairs_seen
    is what was trained, not that part twice."""
    from minireg.train import train

    samples = [{"source": torch.randn(16, 3) * 0.05, "model": torch.randn(32, 3) * 0.05,
                "H0": torch.eye(4)} for _ in range(6)]
    config = TrainConfig(surrogate="dcp", epochs=1, batch_size=2, max_minutes=1e-9,  # 1 batch
                         net_kwargs={"k": 4, "edge_channels": [8], "emb_dims": 8, "heads": 1,
                                     "ff_dims": 8})
    given = {"data": {"dataset": "mine", "split": "train", "pairs": 6},
             "points": {"n_source": None, "n_model": None}, "command": "minireg train ..."}
    train(config, samples, out_dir=tmp_path, progress=False, device="cpu", provenance=given)
    card = checkpoint.export_run_state(tmp_path / "last.pt", tmp_path / "a.pt")
    assert card["exported_from"]["batch"] == 1 and card["pairs_seen"] == 2


def test_train_config_ignores_fields_a_later_minireg_dropped():
    config = train_config({"surrogate": "rpmnet", "mode": "plain", "retired_field": 1,
                           "diffusion": {"T": 50}})
    assert (config.surrogate, config.mode, config.diffusion.T) == ("rpmnet", "plain", 50)


@pytest.mark.parametrize("entry, says", [
    ({"points": "abc"}, r"points must be an object"),
    ({"points": {"n_source": -3}}, r"points: 'n_source' must be an integer >= 1, got -3"),
    ({"inference": "linear"}, r"'inference' must be an object of InferenceConfig's fields"),
    ({"inference": {"kind": "linear"}}, r"'inference' has unknown key\(s\) \['kind'\]"),
    ({"inference": {"schedule": "sigmoid"}}, r"inference: 'schedule' must be None or one of"),
    ({"inference": {"steps": 0}}, r"inference: 'steps' must be an integer >= 1, got 0"),
    ({"inference": {"deterministic": "yes"}}, r"inference: 'deterministic' must be True or False"),
])
def test_a_bad_card_entry_is_named(entry, says):
    """Issue 32: a card with "points": "abc" raised AttributeError; a bare-string
    inference_schedule was silently ignored."""
    card = {"name": "mine", **entry}
    with pytest.raises(ValueError, match=f"card 'mine': {says}"):
        InferenceConfig.from_card(card, DiffusionConfig())


def test_table2_beside_paper_puts_every_paper_column_next_to_ours():
    ours = {"re_5deg": 0.5, "re_10deg": 0.75, "te_1cm": 0.8, "te_2cm": 0.9}
    text = paper.table2_beside_paper({"Random infer.": (ours, 80), "2 steps": (ours, 80)})
    lines = text.splitlines()
    assert len(lines) == 4 and lines[0].count("paper") == 3

    def cells(line):
        return [c.strip() for c in line.strip().strip("|").split("|")]

    random, two = cells(lines[2]), cells(lines[3])
    assert random[:6] == ["Random infer.", "80", "0.50", "0.75", "0.80", "0.90"]
    theirs = paper.PAPER_TABLE2["Random infer."]
    assert random[6:] == [" / ".join(f"{v:.2f}" for v in theirs[d])
                          for d in ("TUD-L", "LINEMOD", "Occluded-LINEMOD")]
    assert two[6:] == ["-", "-", "-"]  # the paper's Table 2 has no such row


# The paper's "Improvement" rows of Table 1 (Diff-X minus X, printed separately): an independent
# check of the eight learned entries typed into PAPER_TABLE1.
PAPER_TABLE1_IMPROVEMENT = {
    "DCP": {"TUD-L": (0.42, 0.23, 0.69, 0.68), "LINEMOD": (0.16, 0.29, 0.54, 0.55),
            "Occluded-LINEMOD": (0.07, 0.17, 0.27, 0.30)},
    "RPMNet": {"TUD-L": (0.17, 0.01, 0.09, 0.05), "LINEMOD": (0.13, 0.29, 0.29, 0.27),
               "Occluded-LINEMOD": (0.09, 0.16, 0.14, 0.12)},
}


def test_paper_table1_rows_agree_with_its_improvement_rows_and_table2():
    rows = paper.PAPER_TABLE1
    for plain, gains in PAPER_TABLE1_IMPROVEMENT.items():
        for dataset, gain in gains.items():
            diff = [d - p for d, p in zip(rows[f"Diff-{plain}"][dataset], rows[plain][dataset],
                                          strict=True)]
            assert diff == pytest.approx(gain, abs=1e-9), (plain, dataset)
    assert set(experiments.SHIPPED) <= set(rows) and {"ICP", "FGR"} <= set(rows)
    for row, blocks in rows.items():
        assert set(blocks) <= set(paper.TABLE1_DATASETS), row
        assert all(len(v) == 4 and all(0 <= x <= 1 for x in v) for v in blocks.values()), row
    assert set(rows["RIENet"]) == {"TUD-L"}  # the paper reports it on TUD-L only
    assert rows["ICP"]["TUD-L"] == (0.02, 0.02, 0.01, 0.14)  # REFERENCE.md's classical row
    # Table 2's plain and default rows are Table 1's DCP and Diff-DCP
    assert paper.PAPER_TABLE2["DCP"] == rows["DCP"]
    assert paper.PAPER_TABLE2["DCP+DiffAug+Rev."] == rows["Diff-DCP"]


class _Block:
    """An EvalResult's two pieces that table1_beside_paper reads: methods and summaries."""

    def __init__(self, summaries):
        self.methods, self.summaries, self.te_fields = list(summaries), summaries, set()

    def summary(self, row, te_field="te_cm"):
        self.te_fields.add(te_field)
        return self.summaries[row]


def test_table1_beside_paper_interleaves_ours_and_the_papers_and_dashes_what_is_missing():
    ours = {"n": 40, "re_5deg": 0.5, "re_10deg": 0.75, "te_1cm": 0.8, "te_2cm": 0.9, "add_01d": 0.1}
    block = _Block({"Diff-DCP": ours, "RANSAC + ICP": ours})
    text = paper.table1_beside_paper(block, "Occluded-LINEMOD",
                                           rows=["DCP", "Diff-DCP", "RANSAC + ICP"])
    assert block.te_fields == {"te_cam2_cm2"}  # the paper code's TE: squared, camera frame

    def cells(line):
        return [c.strip() for c in line.strip().strip("|").split("|")]

    head, _, dcp, diff, ransac = (cells(line) for line in text.splitlines())
    assert head == ["Method", "pairs", "5°", "paper", "10°", "paper", "1cm² (cam)", "paper",
                    "2cm² (cam)", "paper"]
    theirs = [f"{v:.2f}" for v in paper.PAPER_TABLE1["Diff-DCP"]["Occluded-LINEMOD"]]
    assert diff == ["Diff-DCP", "40", "0.50", theirs[0], "0.75", theirs[1], "0.80", theirs[2],
                    "0.90", theirs[3]]
    assert dcp[:3] == ["DCP", "—", "—"] and dcp[3::2] == ["0.03", "0.12", "0.11", "0.27"]
    assert dcp[4::2] == ["—"] * 3  # no checkpoint: ours dashed, the paper's row kept
    assert ransac[3::2] == ["—"] * 4  # not a row of the paper
    # every row of the result by default; plain cm with the Euclidean TE; a block that did not run
    plain = paper.table1_beside_paper(block, "TUD-L", te_field="te_cm").splitlines()
    assert [cells(line)[0] for line in plain[2:]] == ["Diff-DCP", "RANSAC + ICP"]
    assert cells(plain[0])[6] == "1cm" and block.te_fields == {"te_cam2_cm2", "te_cm"}
    none = paper.table1_beside_paper(None, "LINEMOD", rows=["RIENet", "ICP"]).splitlines()
    assert cells(none[2])[1:] == ["—"] * 9  # RIENet: the paper reports TUD-L only
    assert cells(none[3])[3::2] == ["0.00", "0.01", "0.04", "0.27"]
    with pytest.raises(ValueError, match="dataset must be one of"):
        paper.table1_beside_paper(block, "LM-O")
