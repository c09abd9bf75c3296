import subprocess
import sys

import pytest

from minireg.cli import build_parser, main
from minireg.inference import CHECKPOINT_DIR, SHIPPED


def test_help_lists_the_commands():
    res = subprocess.run([sys.executable, "-m", "minireg.cli", "--help"], check=False,
                         capture_output=True, text=True)
    assert res.returncode == 0
    for cmd in ("train", "eval", "synth"):
        assert cmd in res.stdout


def test_train_flags_reach_the_config():
    args = build_parser().parse_args(["train", "--model", "rpmnet", "--mode", "plain", "--T", "50",
                                      "--schedule", "linear", "--gamma-rot", "0.05"])
    assert (args.model, args.mode, args.T, args.schedule, args.gamma_rot) == \
        ("rpmnet", "plain", 50, "linear", 0.05)


def test_real_dataset_without_root_says_how_to_get_it():
    with pytest.raises(SystemExit, match="download_bop.py --dataset tudl"):
        main(["eval", "--dataset", "tudl", "--no-baselines"])


@pytest.mark.skipif(not all((CHECKPOINT_DIR / f"{c}.pt").exists() for c in SHIPPED.values()),
                    reason="checkpoints not shipped")
def test_eval_runs_shipped_checkpoints_on_synth(capsys):
    assert main(["eval", "--limit", "3", "--no-baselines", "--quiet"]) == 0
    out = capsys.readouterr().out
    for row in SHIPPED:
        assert f"| {row} " in out
    for plain in ("DCP", "RPMNet"):  # each Diff- row against its plain row, on the same pairs
        assert f"Diff-{plain} vs {plain}, 95% paired-bootstrap interval: 5 deg " in out


@pytest.mark.skipif(not (CHECKPOINT_DIR / "dcp.pt").exists(), reason="checkpoints not shipped")
def test_eval_batch_size_times_learned_methods_per_batch(capsys):
    assert main(["eval", "--limit", "4", "--no-baselines", "--quiet", "--methods", "DCP",
                 "--batch-size", "2"]) == 0
    out = capsys.readouterr().out
    assert "| DCP " in out and "DCP ran 2 pairs per call (throughput)" in out
    with pytest.raises(SystemExit, match="--batch-size must be >= 1"):
        main(["eval", "--no-baselines", "--batch-size", "0"])
