"""minireg.checkpoint: safe reads and atomic writes of .pt files (issue 32)."""

from pathlib import Path

import pytest
import torch

from minireg import checkpoint as ckpt


def test_read_pt_refuses_a_pickle_that_would_run_code(tmp_path, hostile):
    obj, marker = hostile
    torch.save({"x": obj}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match=r"bad\.pt cannot be read: .*could run code: refused"):
        ckpt.read_pt(tmp_path / "bad.pt")
    assert not marker.exists()


@pytest.mark.parametrize("content, says", [(b"", "empty or truncated"),
                                           (b'{"a": 1}', "not a torch.save file"),
                                           (None, "corrupt or truncated")])
def test_read_pt_names_the_file_and_the_problem(tmp_path, content, says):
    path = tmp_path / "f.pt"
    if content is None:  # a torch.save zip cut short
        torch.save({"w": torch.zeros(1000)}, path)
        path.write_bytes(path.read_bytes()[:2000])
    else:
        path.write_bytes(content)
    with pytest.raises(ValueError, match=f"f.pt cannot be read.*{says}"):
        ckpt.read_pt(path)


def test_save_pt_on_a_full_disk_keeps_the_old_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = ckpt.save_pt({"w": torch.ones(3)}, tmp_path / "last.pt")

    def full(obj, f):
        Path(f).write_bytes(b"partial")
        raise RuntimeError("[enforce fail at inline_container.cc:664] . unexpected pos 64 vs 0")

    monkeypatch.setattr(ckpt.torch, "save", full)
    with pytest.raises(OSError, match=r"^\[Errno 28\] no space left on the device writing "
                                      r".*last\.pt \(nothing written"):
        ckpt.save_pt({"w": torch.zeros(3)}, path)
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]
    assert torch.equal(ckpt.read_pt(path)["w"], torch.ones(3))


def test_an_interrupted_write_leaves_no_temporary(tmp_path, monkeypatch):
    def interrupted(obj, f):
        Path(f).write_bytes(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(ckpt.torch, "save", interrupted)
    with pytest.raises(KeyboardInterrupt):
        ckpt.save_pt({}, tmp_path / "x.pt")
    assert list(tmp_path.iterdir()) == []


def test_every_file_carries_its_format_version_and_a_newer_one_is_refused(tmp_path):
    from minireg.diffusion import DiffusionConfig
    from minireg.nets import build_surrogate

    net = build_surrogate("dcp", k=4, edge_channels=[8], emb_dims=8, heads=1, ff_dims=8)
    path = tmp_path / "mine.pt"
    ckpt.save_checkpoint(path, net, "dcp", DiffusionConfig(), {"name": "mine"})
    state = ckpt.read_pt(path)
    assert state["format_version"] == ckpt.FORMAT_VERSION
    assert ckpt.load_checkpoint(path)[2] == {"name": "mine"}
    state["format_version"] = ckpt.FORMAT_VERSION + 1
    torch.save(state, path)
    with pytest.raises(ValueError, match=r"mine\.pt has format_version 2: written by a newer "
                                         r"minireg"):
        ckpt.load_checkpoint(path)


def test_a_shipped_name_is_a_path_under_the_checkpoint_folder():
    assert ckpt.checkpoint_path("tudl/diff-dcp") == ckpt.CHECKPOINT_DIR / "tudl/diff-dcp.pt"
    assert str(ckpt.checkpoint_path("runs/x/last.pt")) == "runs/x/last.pt"
