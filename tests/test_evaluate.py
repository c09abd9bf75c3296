"""Tests for minireg.evaluate: oracle / identity methods on fake samples, JSON, Table 1 rendering."""

import json
import math
import re

import pytest
import torch

from minireg.evaluate import evaluate
from minireg.lie import se3_inverse, transform_points
from minireg.lie_sampling import random_se3
from minireg.metrics import map_at, rotation_error_deg
from minireg.results import EvalResult
from minireg.tables import table


def fake_samples(n=3, seed=0):
    """Samples whose source is the first N model points moved by H0^-1 (known correspondences)."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for i, obj in zip(range(n), [1, 1, 2], strict=False):
        model = 0.05 * torch.randn(64, 3, generator=g, dtype=torch.float64)
        H0 = random_se3(1, 0.02, generator=g, dtype=torch.float64)[0]
        c = torch.tensor([0.0, 0.0, 0.7], dtype=torch.float64) + 0.05 * torch.randn(3, generator=g)
        R0, t0 = H0[:3, :3], H0[:3, 3]
        T = torch.eye(4, dtype=torch.float64)  # cam_T_m2c = [[R0^T, c - R0^T t0], [0, 1]]
        T[:3, :3], T[:3, 3] = R0.T, c - R0.T @ t0
        out.append({"source": transform_points(se3_inverse(H0), model[:32]).float(),
                    "model": model.float(), "H0": H0.float(), "cam_T_m2c": T.float(),
                    "source_centroid": c.float(), "obj_id": obj, "scene_id": 1, "im_id": i,
                    "visib_fract": 0.9, "model_diameter": 0.2, "symmetric": False})
    return out


def oracle(source, model):
    """Kabsch on the index correspondences source[i] <-> model[i] (exact for fake_samples)."""
    X, Y = source.double(), model[: len(source)].double()
    mx, my = X.mean(0), Y.mean(0)
    U, _, Vt = torch.linalg.svd((Y - my).T @ (X - mx))
    D = torch.diag(torch.tensor([1.0, 1.0, torch.linalg.det(U @ Vt).sign().item()],
                                dtype=torch.float64))
    H = torch.eye(4, dtype=torch.float64)
    H[:3, :3] = U @ D @ Vt
    H[:3, 3] = my - H[:3, :3] @ mx
    return H.float()


def identity(source, model):
    return torch.eye(4)


def nan_method(source, model):
    return torch.full((4, 4), math.nan)


@pytest.fixture(scope="module")
def result():
    with pytest.warns(UserWarning, match="method 'nan' returned 3 of 3 predictions non-finite"):
        return evaluate({"oracle": oracle, "identity": identity, "nan": nan_method},
                        fake_samples(), progress=False, name="fake")


def test_oracle_is_perfect(result):
    s = result.summary("oracle")
    assert s["n"] == 3
    for key in ("re_5deg", "re_10deg", "te_1cm", "te_2cm", "add_01d"):
        assert s[key] == 1.0, key
    assert max(result.errors["oracle"]["re_deg"]) < 0.05
    assert max(result.errors["oracle"]["te_cam_cm"]) < 1e-3
    assert all(ms > 0 for ms in result.errors["oracle"]["time_ms"])
    assert {o: v["re_5deg"] for o, v in result.per_object("oracle").items()} == {1: 1.0, 2: 1.0}
    assert result.per_object("oracle")[1]["n"] == 2


def test_identity_matches_direct_metrics(result):
    samples = fake_samples()
    re = torch.stack([rotation_error_deg(torch.eye(3), s["H0"]) for s in samples]).double()
    torch.testing.assert_close(result.values("identity", "re_deg"), re)
    te = torch.stack([100 * s["H0"][:3, 3].double().norm() for s in samples])
    torch.testing.assert_close(result.values("identity", "te_cm"), te, rtol=1e-5, atol=1e-6)
    s = result.summary("identity")
    assert s["re_5deg"] == map_at(re, [5])[5.0]
    assert s["te_2cm"] == map_at(te, [2])[2.0]
    assert result.summary("identity", te_field="te2_cm2")["te_2cm"] == map_at(te**2, [2])[2.0]
    assert result.instances[2] == {"obj_id": 2, "scene_id": 1, "im_id": 2, "visib_fract": 0.9,
                                   "model_diameter": 0.2, "symmetric": False}


def test_failed_predictions_are_misses(result):
    s = result.summary("nan")
    assert s["re_5deg"] == 0.0 and s["te_2cm"] == 0.0 and s["add_01d"] == 0.0
    assert result.errors["nan"]["re_deg"] == [None, None, None]
    assert result.invalid == {"oracle": 0, "identity": 0, "nan": 3}


def scaled_oracle(source, model):
    """The right translation with ``2 R``: scored 0 deg and a hit before issue 11."""
    H = oracle(source, model)
    H[:3, :3] *= 2
    return H


def reflected_oracle(source, model):
    H = oracle(source, model)
    H[:3, 2] *= -1  # det = -1
    return H


def test_non_rotation_predictions_are_counted_misses(tmp_path):
    methods = {"oracle": oracle, "scaled": scaled_oracle, "reflected": reflected_oracle}
    with pytest.warns(UserWarning) as record:
        res = evaluate(methods, fake_samples(), progress=False, warmup=0)
    lines = sorted(str(w.message) for w in record)
    assert len(lines) == 2 and "'reflected' returned 3 of 3" in lines[0] and "'scaled'" in lines[1]
    assert res.invalid == {"oracle": 0, "scaled": 3, "reflected": 3}
    for m in ("scaled", "reflected"):
        s = res.summary(m)
        assert (s["n"], s["re_5deg"], s["te_1cm"], s["te_2cm"], s["add_01d"]) == (3, 0, 0, 0, 0), m
        assert res.errors[m]["te_cm"] == [None] * 3 and res.errors[m]["add_pass"] == [False] * 3
    assert res.summary("oracle")["re_5deg"] == 1.0
    res.to_json(tmp_path / "inv.json")
    assert EvalResult.from_json(tmp_path / "inv.json").invalid == res.invalid


def test_json_round_trip(result, tmp_path):
    path = tmp_path / "res.json"
    result.to_json(path)
    doc = json.loads(path.read_text())  # strict JSON: NaN written as null
    assert doc["errors"]["nan"]["te_cm"] == [None, None, None]
    back = EvalResult.from_json(path)
    assert back.methods == result.methods and back.name == "fake"
    assert back.instances == result.instances
    assert back.errors == result.errors
    torch.testing.assert_close(torch.tensor(back.poses["oracle"]),
                               torch.tensor(result.poses["oracle"]))
    assert table(back, show_time=False) == table(result, show_time=False)
    (tmp_path / "other.json").write_text('{"format": "something else"}')
    with pytest.raises(ValueError, match="not a minireg EvalResult"):
        EvalResult.from_json(tmp_path / "other.json")


def test_json_non_finite_metadata_and_atomic_write(result, tmp_path):
    """Issue 11: NaN visib_fract crashed to_json half-way, leaving a truncated file."""
    path = tmp_path / "res.json"
    result.to_json(path)
    good = path.read_text()
    res = EvalResult(instances=[dict(result.instances[0], visib_fract=math.nan)],
                     errors={"A": {"re_deg": [math.inf], "time_ms": [1.0]}},
                     poses={"A": [[math.nan] + [0.0] * 15]}, name="meta")
    res.to_json(path)
    doc = json.loads(path.read_text())
    assert doc["instances"][0]["visib_fract"] is None and doc["errors"]["A"]["re_deg"] == [None]
    back = EvalResult.from_json(path)
    assert back.instances[0]["visib_fract"] is None and math.isnan(back.poses["A"][0][0])
    assert back.values("A", "re_deg").isnan().all()
    result.to_json(path)
    broken = EvalResult(instances=[{"obj_id": object()}])
    with pytest.raises(TypeError, match=r"to_json\(.*res\.json\).*object is not JSON serializable"):
        broken.to_json(path)
    assert path.read_text() == good  # the previous good file survives
    assert sorted(p.name for p in tmp_path.iterdir()) == ["res.json"]  # no temporary left


def test_from_json_names_the_file_and_the_problem(result, tmp_path):
    good = tmp_path / "good.json"
    result.to_json(good)
    text = good.read_text()
    kinds = json.dumps({"format": "minireg.EvalResult/1", "instances": {}, "errors": {},
                        "poses": []})
    cases = {"truncated.json": (text[: len(text) // 2], "not JSON"),
             "binary.json": (None, "not JSON"),
             "list.json": ("[1, 2]", "not a minireg EvalResult file .format 'list'"),
             "other.json": ('{"format": "x"}', "not a minireg EvalResult file .format 'x'"),
             "keys.json": ('{"format": "minireg.EvalResult/1", "instances": []}',
                           r"without key\(s\) \['errors', 'poses'\]"),
             "kinds.json": (kinds, ("'instances' must be a JSON list, got dict; 'poses' must be "
                                    "a JSON dict, got list")),
             "short.json": (text.replace('"re_deg":[', '"re_deg":[1.0,', 1),
                            "errors of method 'oracle' must be lists of 3 values")}
    for name, (body, message) in cases.items():
        path = tmp_path / name
        if body is None:
            path.write_bytes(b"\xff\xfe\x00garbage")
        else:
            path.write_text(body)
        with pytest.raises(ValueError, match=re.escape(str(path)) + ".*" + message):
            EvalResult.from_json(path)


class BatchedOracle:
    """The oracle over ``(B, N, 3)`` stacks, counting the calls it gets."""

    batched = True

    def __init__(self):
        self.calls = 0

    def __call__(self, source, model):
        self.calls += 1
        if source.dim() == 2:
            return oracle(source, model)
        return torch.stack([oracle(s, m) for s, m in zip(source, model, strict=True)])


def test_batched_methods_run_in_stacks_with_the_same_errors(result, tmp_path):
    batched = BatchedOracle()
    res = evaluate({"oracle": batched, "identity": identity}, fake_samples(), progress=False,
                   warmup=0, batch_size=2)
    assert batched.calls == 2  # pairs (0, 1) and (2,)
    assert res.batch_sizes == {"oracle": 2, "identity": 1}  # plain functions stay per pair
    assert result.batch_sizes == {"oracle": 1, "identity": 1, "nan": 1}
    for field in ("re_deg", "te_cm", "add_cm"):
        assert res.errors["oracle"][field] == pytest.approx(result.errors["oracle"][field], abs=1e-6)
    times = res.errors["oracle"]["time_ms"]
    assert times[0] == times[1]  # one call's time, shared by the pairs in it
    res.to_json(tmp_path / "b.json")
    assert EvalResult.from_json(tmp_path / "b.json").batch_sizes == res.batch_sizes
    uneven = fake_samples(2)
    uneven[1] = dict(uneven[1], source=uneven[1]["source"][:20])
    with pytest.raises(ValueError, match="equal 'source' shapes"):
        evaluate({"oracle": BatchedOracle()}, uneven, progress=False, warmup=0, batch_size=2)
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        evaluate({"oracle": oracle}, fake_samples(1), progress=False, batch_size=0)


def test_bad_method_output_is_named():
    with pytest.raises(ValueError, match="'bad' returned \\(3, 4\\) for sample 0"):
        evaluate({"bad": lambda s, m: torch.eye(4)[:3]}, fake_samples(1), progress=False)
    with pytest.raises(ValueError, match="no samples"):
        evaluate({"identity": identity}, [], progress=False)


def test_progress_off_is_silent(capsys):
    evaluate({"identity": identity}, fake_samples(1), progress=False)
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""


# ---- Table 1 rendering (snapshots) -------------------------------------------------------------

def hand_result(name=None):
    """A result with chosen errors: A is right on 2/4 (RE), B on 1/4; times 10 and 2.5 ms."""
    inst = [{"obj_id": o, "scene_id": 1, "im_id": i, "visib_fract": 1.0, "model_diameter": None,
             "symmetric": None} for i, o in enumerate([1, 1, 2, 2])]
    none4 = [None] * 4

    def rows(re, te, ms):
        return {"re_deg": re, "te_cm": te, "te2_cm2": [t * t for t in te], "te_cam_cm": te,
                "te_cam2_cm2": [t * t for t in te], "add_cm": none4, "add_pass": none4, "time_ms": [ms] * 4}

    errors = {"A": rows([1.0, 4.0, 7.0, 20.0], [0.5, 1.2, 1.5, 3.0], 10.0),
              "B": rows([3.0, 30.0, 60.0, 90.0], [0.9, 2.5, 5.0, 0.2], 2.5)}
    return EvalResult(instances=inst, errors=errors, poses={"A": [], "B": []}, name=name)


def test_table_markdown_snapshot():
    assert table(hand_result()) == (
        "| Method | 5°   | 10°  | 1cm  | 2cm  | ms    |\n"
        "|:-------|-----:|-----:|-----:|-----:|------:|\n"
        "| A      | 0.50 | 0.75 | 0.25 | 0.75 | 10.00 |\n"
        "| B      | 0.25 | 0.25 | 0.50 | 0.50 |  2.50 |\n")


def test_table_datasets_csv_and_missing_methods():
    only_a = hand_result()
    del only_a.errors["B"]
    results = {"TUD-L": hand_result(), "LM-O": only_a}
    assert table(results, fmt="csv", show_time=False) == (
        "Method,TUD-L 5°,TUD-L 10°,TUD-L 1cm,TUD-L 2cm,LM-O 5°,LM-O 10°,LM-O 1cm,LM-O 2cm\n"
        "A,0.50,0.75,0.25,0.75,0.50,0.75,0.25,0.75\n"
        "B,0.25,0.25,0.50,0.50,-,-,-,-\n")
    assert table(results, dataset_names=["LM-O"], fmt="csv", show_time=False) == (
        "Method,LM-O 5°,LM-O 10°,LM-O 1cm,LM-O 2cm\nA,0.50,0.75,0.25,0.75\n")
    per_obj = table(results, per_object=True, show_time=False)
    assert per_obj.splitlines()[:3] == [
        "| Dataset | Method | Object | N | 5°   | 10°  | 1cm  | 2cm  |",
        "|:--------|:-------|-------:|--:|-----:|-----:|-----:|-----:|",
        "| TUD-L   | A      |      1 | 2 | 1.00 | 1.00 | 0.50 | 1.00 |"]
    assert len(per_obj.splitlines()) == 2 + 4 + 2  # TUD-L: A, B x 2 objects; LM-O: A x 2
    with pytest.raises(KeyError, match="LM"):
        table(results, dataset_names=["LM"])
    with pytest.raises(ValueError, match="fmt"):
        table(results, fmt="latex")


def test_table_squared_and_per_object_snapshot():
    sq = table(hand_result("toy"), te_field="te2_cm2", fmt="csv", show_time=False)
    assert sq.splitlines() == ["Method,toy 5°,toy 10°,toy 1cm²,toy 2cm²",
                               "A,0.50,0.75,0.25,0.50", "B,0.25,0.25,0.50,0.50"]
    assert table(hand_result(), per_object=True) == (
        "| Method | Object | N | 5°   | 10°  | 1cm  | 2cm  | ms    |\n"
        "|:-------|-------:|--:|-----:|-----:|-----:|-----:|------:|\n"
        "| A      |      1 | 2 | 1.00 | 1.00 | 0.50 | 1.00 | 10.00 |\n"
        "| A      |      2 | 2 | 0.00 | 0.50 | 0.00 | 0.50 | 10.00 |\n"
        "| B      |      1 | 2 | 0.50 | 0.50 | 0.50 | 0.50 |  2.50 |\n"
        "| B      |      2 | 2 | 0.00 | 0.00 | 0.50 | 0.50 |  2.50 |\n")


def test_a_new_metric_is_one_registry_line(monkeypatch):
    """The worked example of docs/architecture.md: a registry entry gives a summary key and a
    column; with the field stored per instance (its PoseErrors field) that is all."""
    from minireg import results
    res = hand_result()
    for m, chamfer in (("A", [0.2, 0.4, 3.0, None]), ("B", [5.0] * 4)):
        res.errors[m]["chamfer_cm"] = chamfer
    monkeypatch.setitem(results.METRICS, "chamfer_cm", results.Metric(
        "chamfer_cm", "cm", "below", "chamfer_{thr:g}cm", (0.5,), "cm CD"))
    assert res.summary("A")["chamfer_0.5cm"] == 0.5  # None (undefined) is a miss
    assert table(res, fmt="csv", show_time=False).splitlines() == [
        "Method,5°,10°,1cm,2cm,0.5cm CD", "A,0.50,0.75,0.25,0.75,0.50", "B,0.25,0.25,0.50,0.50,0.00"]


def test_an_unknown_te_field_is_named():
    for call in (lambda: table(hand_result(), te_field="te_mm"),
                 lambda: hand_result().summary("A", te_field="te_mm")):
        with pytest.raises(ValueError, match="te_field must be one of .*got 'te_mm'"):
            call()


def test_result_fields_keep_their_order_and_labels():
    from minireg import results
    assert results.ERROR_FIELDS == ("re_deg", "te_cm", "te2_cm2", "te_cam_cm", "te_cam2_cm2",
                                    "add_cm", "add_pass", "time_ms")  # saved JSON field order
    assert results.TE_FIELDS == {"te_cm": "cm", "te2_cm2": "cm²", "te_cam_cm": "cm (cam)",
                                 "te_cam2_cm2": "cm² (cam)"}
