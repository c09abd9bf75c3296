"""Recipes (issue 30): every shipped checkpoint names one, each agrees with the card it
transcribes, each builds and trains one batch, and run_recipe runs stages in order, resumably."""

import json
from dataclasses import asdict, replace

import pytest
import torch

from minireg import recipes
from minireg.checkpoint import CHECKPOINT_DIR, checkpoint_path, load_checkpoint
from minireg.cli import main
from minireg.inference_config import InferenceConfig
from minireg.lie import transform_points
from minireg.lie_sampling import random_se3
from minireg.nets import build_surrogate
from minireg.train import train

SHIPPED_CARDS = sorted(CHECKPOINT_DIR.rglob("*.json"))


def _card(recipe):
    return json.loads(checkpoint_path(recipe.checkpoint).with_suffix(".json").read_text())


@pytest.mark.parametrize("path", SHIPPED_CARDS, ids=lambda p: str(p.relative_to(CHECKPOINT_DIR)))
def test_every_shipped_card_names_its_recipe(path):
    card = json.loads(path.read_text())
    recipe = recipes.get_recipe(card["recipe"]["name"])
    assert checkpoint_path(recipe.checkpoint) == path.with_suffix(".pt")


SHIPPED_RECIPES = [n for n, r in recipes.RECIPES.items() if checkpoint_path(r.checkpoint).exists()]


def test_most_recipes_have_a_shipped_checkpoint():
    assert len(SHIPPED_RECIPES) >= 13  # the rest are Table 1 rows being grown


@pytest.mark.parametrize("name", SHIPPED_RECIPES)
def test_a_recipe_agrees_with_the_stages_its_card_records(name):
    recipe = recipes.RECIPES[name]
    card = _card(recipe)
    runs = card.get("stages") or card["recipe"].get("stages") or [card]  # by hand, grown, one
    assert len(runs) == len(recipe.stages)
    for k, run in enumerate(runs):
        config, stored = recipe.config(k), run["train_config"]
        assert config.surrogate == stored.get("surrogate", stored.get("model"))
        for key in ("mode", "lr", "batch_size", "match_weight", "net_kwargs"):
            mine = getattr(config, key)
            assert mine == stored.get(key, mine), f"stage {k + 1}: {key} {mine!r} differs"
        assert asdict(config.diffusion) == stored["diffusion"]
        assert config.first_step_fraction == stored.get("first_step_fraction", 0.0)
        stage = recipe.stages[k]  # a "val" stage ran its epochs and kept one of them
        kept = run["epochs_completed"]
        assert kept == stage.epochs if stage.keep == "last" else 1 <= kept <= stage.epochs
    repeats = {str(o): n for o, n in recipe.repeats(len(runs) - 1).items()}
    assert repeats == card["data"].get("repeat_objects", {})  # the last stage's data
    net = build_surrogate(config.surrogate, **config.net_kwargs)
    net = net.with_options(**recipe.export.get("net_options", {}))
    assert net.config() == card["net_config"]
    trained = {"mode": config.mode, "points": recipe.points}
    expected = InferenceConfig.from_training(trained, config.diffusion)
    assert InferenceConfig.from_card(card) == expected.replace(**recipe.export.get("inference", {}))


@pytest.mark.parametrize("name", list(recipes.RECIPES))
def test_a_recipes_first_stage_builds_and_trains_one_batch(name, one_thread):
    recipe = recipes.RECIPES[name]
    g = torch.Generator().manual_seed(0)
    samples = []
    for obj in (1, 2):  # stand-in pairs with obj_id, as the renders give (share_models needs it)
        model = 0.05 * torch.randn(128, 3, generator=g)
        H0 = random_se3(1, trans_scale=0.02, generator=g)[0]
        samples.append({"source": transform_points(torch.linalg.inv(H0), model[:64]),
                        "model": model, "H0": H0, "obj_id": obj})
    config = replace(recipe.config(0), epochs=1, batch_size=2)
    _, log = train(config, samples, progress=False, device="cpu")
    assert log["epochs"][0]["pairs"] == 2 and torch.isfinite(torch.tensor(log["epochs"][0]["loss"]))


def test_list_recipes_prints_every_name(capsys):
    assert main(["train", "--list-recipes"]) == 0
    assert capsys.readouterr().out.split() == list(recipes.RECIPES)


def test_a_recipe_takes_no_other_training_flag(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--recipe", "tudl/dcp", "--lr", "0.1"])
    assert "the recipe holds every training setting; got --lr" in capsys.readouterr().err


TINY = recipes.Recipe("test/tiny", "synth", {"surrogate": "dcp", "mode": "diffusion",
                                            "net_kwargs": {"k": 4, "edge_channels": [8],
                                                           "emb_dims": 8, "heads": 1,
                                                           "ff_dims": 8}},
                      (recipes.Stage("from scratch", 1),
                       recipes.Stage("lower lr", 2, {"lr": 3e-4}, keep="val")),
                      points={"n_source": 32, "n_model": 48})


def test_run_recipe_runs_each_stage_from_the_last_ones_kept_weights(tmp_path, monkeypatch):
    g = torch.Generator().manual_seed(1)
    samples = [{"source": 0.05 * torch.randn(40, 3, generator=g),
                "model": 0.05 * torch.randn(60, 3, generator=g), "H0": torch.eye(4),
                "obj_id": 1} for _ in range(4)]
    monkeypatch.setitem(recipes.RECIPES, TINY.name, TINY)
    monkeypatch.setattr(recipes, "training_set", lambda recipe, stage, limit=None:
                        recipes.PairDataset(samples, **recipe.points))
    scored = []

    def val_scores(recipe, runs, progress):
        scored.append([p.name for p in runs])
        return {p.name: float(i == 0) for i, p in enumerate(runs)}  # epoch001 scores best

    monkeypatch.setattr(recipes, "_val_scores", val_scores)
    card = recipes.run_recipe(TINY.name, tmp_path, progress=False)
    assert scored == [["epoch001.pt", "epoch002.pt"]]
    kept = json.loads((tmp_path / "stage2" / "kept.json").read_text())
    assert kept["file"] == "epoch001.pt"
    stage2 = load_checkpoint(tmp_path / "stage2" / "last.pt")[2]["run_state"]["log"]["config"]
    assert stage2["init"] == str(tmp_path / "stage1" / "last.pt") and stage2["lr"] == 3e-4
    assert card["recipe"]["name"] == "test/tiny" and len(card["recipe"]["stages"]) == 2
    assert card["exported_from"]["file"] == str(tmp_path / "stage2" / "epoch001.pt")
    assert json.loads((tmp_path / "tiny.json").read_text())["recipe"] == card["recipe"]
    again = recipes.run_recipe(TINY.name, tmp_path, progress=False)  # every stage done: no training
    assert scored == [["epoch001.pt", "epoch002.pt"]] and again["recipe"] == card["recipe"]
    first, second = card["recipe"]["stages"]
    assert second["train_config"]["lr"] == 3e-4 and second["epochs_completed"] == 1  # kept epoch 1
    assert first["trained_at_commits"] == [first["begun_at_commit"]]


def test_a_stage_resumed_at_another_commit_names_both(tmp_path, monkeypatch):
    begun = tmp_path / "begun.json"
    for commit in ("aaa1111", "aaa1111", "bbb2222+dirty"):  # start, resume, resume after a change
        monkeypatch.setattr(recipes, "_commit", lambda c=commit: c)
        recipes._note_commit(begun)
    assert json.loads(begun.read_text()) == {"commit": "aaa1111",
                                             "commits": ["aaa1111", "bbb2222+dirty"]}
