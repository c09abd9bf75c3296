"""Tests for minireg.bop_results: the BOP toolkit's results CSV, written and read back."""

import pytest
import torch

from minireg.bop_results import (
    HEADER,
    bop_filename,
    bop_results_paths,
    bop_rows,
    read_bop_results,
    write_bop_results,
    write_method_results,
)
from minireg.evaluate import evaluate
from minireg.frames import cam_T_m2c_to_H0
from minireg.lie import transform_points
from minireg.lie_sampling import random_se3
from minireg.metrics import rotation_error_deg


def _samples(n=5, seed=0):
    """Pairs in two images with BOP poses; ``source`` is the first model points in the source
    frame, so a method can look its ground truth up by the identity of the cloud."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for i in range(n):
        model = 0.05 * torch.randn(40, 3, generator=g, dtype=torch.float64)
        cam_T_m2c = random_se3(1, 0.1, generator=g, dtype=torch.float64)[0]
        cam_T_m2c[2, 3] += 0.8
        c = torch.tensor([0.01, -0.02, 0.75], dtype=torch.float64)
        H0 = cam_T_m2c_to_H0(cam_T_m2c, c)
        source = transform_points(torch.linalg.inv(H0), model[:20])
        out.append({"source": source, "model": model, "H0": H0, "cam_T_m2c": cam_T_m2c,
                    "source_centroid": c, "obj_id": 1 + i % 3, "scene_id": 2, "im_id": i // 3})
    return out


def _ground_truth(samples):
    lookup = {id(s["source"]): s["H0"] for s in samples}
    return lambda source, model: lookup[id(source)]


def test_ground_truth_written_as_predictions_reads_back_with_zero_error(tmp_path):
    samples = _samples()
    result = evaluate({"GT": _ground_truth(samples)}, samples, progress=False, warmup=0)
    path = write_bop_results(tmp_path / bop_filename("GT", "tudl"), bop_rows(result, "GT", samples))
    assert path.read_text().splitlines()[0] == ",".join(HEADER)
    rows = read_bop_results(path)
    assert [(r["scene_id"], r["im_id"], r["obj_id"]) for r in rows] == [
        (s["scene_id"], s["im_id"], s["obj_id"]) for s in samples]
    for r, s in zip(rows, samples, strict=True):
        R_gt, t_gt_mm = s["cam_T_m2c"][:3, :3], 1000 * s["cam_T_m2c"][:3, 3]
        assert rotation_error_deg(r["R"], R_gt) < 1e-3  # degrees; arccos near 1 amplifies rounding
        assert (r["t"] - t_gt_mm).abs().max() < 1e-5  # mm
    times = {}
    for r in rows:  # one time per image: the sum of its pairs' times
        assert times.setdefault((r["scene_id"], r["im_id"]), r["time"]) == r["time"]
    ms = result.errors["GT"]["time_ms"]
    assert times[2, 0] == pytest.approx(sum(ms[:3]) / 1e3, abs=2e-6)


def test_non_finite_estimates_are_left_out(tmp_path):
    samples = _samples(3)
    nan = torch.full((4, 4), float("nan"))
    with pytest.warns(UserWarning, match="non-finite"):
        result = evaluate({"bad": lambda s, m: nan}, samples, progress=False, warmup=0)
    assert bop_rows(result, "bad", samples) == []


def test_bad_files_and_arguments_are_named(tmp_path):
    bad = tmp_path / "x.csv"
    bad.write_text("scene_id,im_id\n1,2\n")
    with pytest.raises(ValueError, match="x.csv: header must be"):
        read_bop_results(bad)
    bad.write_text(",".join(HEADER) + "\n1,2,3,1.0,1 0 0,0 0 0,0.1\n")
    with pytest.raises(ValueError, match="x.csv, line 2: not a BOP result row"):
        read_bop_results(bad)
    samples = _samples(2)
    result = evaluate({"GT": _ground_truth(samples)}, samples, progress=False, warmup=0)
    with pytest.raises(ValueError, match="no poses of method 'DCP'"):
        bop_rows(result, "DCP", samples)
    with pytest.raises(ValueError, match="1 samples for 2 results"):
        bop_rows(result, "GT", samples[:1])
    assert bop_filename("Diff-DCP (5 steps)", "lmo") == "Diff-DCP-5-steps_lmo-test.csv"


def test_one_file_per_method_in_a_folder_or_one_csv_for_one_method(tmp_path):
    samples = _samples(4)
    truth = _ground_truth(samples)
    result = evaluate({"GT": truth, "GT again": truth}, samples, progress=False, warmup=0)
    paths = bop_results_paths(tmp_path, result.methods, "lmo")
    assert paths == {"GT": tmp_path / "GT_lmo-test.csv",
                     "GT again": tmp_path / "GT-again_lmo-test.csv"}
    assert write_method_results(paths, result, samples) == paths
    for method, path in paths.items():
        assert len(read_bop_results(path)) == 4, method
    one = bop_results_paths(tmp_path / "mine.csv", ["GT"], "lmo")
    assert one == {"GT": tmp_path / "mine.csv"}
    write_method_results(one, result, samples)
    assert (tmp_path / "mine.csv").read_text() == paths["GT"].read_text()


def test_one_csv_for_several_methods_is_refused_before_writing(tmp_path):
    with pytest.raises(ValueError, match=r"r\.csv: 2 methods; give a folder"):
        bop_results_paths(tmp_path / "r.csv", ["DCP", "ICP"], "tudl")
    samples = _samples(2)
    result = evaluate({"GT": _ground_truth(samples)}, samples, progress=False, warmup=0)
    with pytest.raises(ValueError, match="no poses of method 'DCP'"):  # a method that did not run
        write_method_results({"DCP": tmp_path / "d.csv"}, result, samples)
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_leaves_no_partial_results_file(tmp_path, monkeypatch):
    """Issue 32: --bop-results on a full disk left a 0-byte .csv.tmp."""
    import builtins

    from minireg.bop_results import write_bop_results

    real_open = builtins.open

    def full_open(path, mode="r", *args, **kwargs):
        f = real_open(path, mode, *args, **kwargs)
        if "w" in mode:
            f.write = lambda *_: (_ for _ in ()).throw(OSError(28, "No space left on device"))
        return f

    monkeypatch.setattr(builtins, "open", full_open)
    row = {"scene_id": 1, "im_id": 0, "obj_id": 1, "score": 1.0, "R": torch.eye(3),
           "t": torch.zeros(3), "time": 0.1}
    with pytest.raises(OSError, match=r"no space left on the device writing .*m_tudl-test\.csv"):
        write_bop_results(tmp_path / "m_tudl-test.csv", [row])
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


def test_the_bop_toolkit_reads_our_files_as_we_do(tmp_path):
    """The BOP toolkit's own reader (``bop_toolkit_lib.inout``) on a CSV minireg writes: the same
    rows and poses, and the file name it parses. Optional: the toolkit is not on PyPI; install it
    from its repository (``pip install`` of the bop_toolkit source) to run this test."""
    inout = pytest.importorskip("bop_toolkit_lib.inout",
                                reason="the BOP toolkit (bop_toolkit_lib) is not installed")
    samples = _samples()
    result = evaluate({"GT": _ground_truth(samples)}, samples, progress=False, warmup=0)
    path = write_bop_results(tmp_path / bop_filename("GT", "tudl"), bop_rows(result, "GT", samples))
    theirs, ours = inout.load_bop_results(str(path)), read_bop_results(path)
    assert len(theirs) == len(ours)
    for a, b in zip(theirs, ours, strict=True):
        assert (a["scene_id"], a["im_id"], a["obj_id"]) == (b["scene_id"], b["im_id"], b["obj_id"])
        assert torch.allclose(torch.as_tensor(a["R"], dtype=torch.float64), b["R"], atol=1e-9)
        assert torch.allclose(torch.as_tensor(a["t"], dtype=torch.float64).view(3), b["t"],
                              atol=1e-6)
    if hasattr(inout, "parse_result_filename"):  # where the toolkit has it
        assert inout.parse_result_filename(str(path))["dataset"] == "tudl"
