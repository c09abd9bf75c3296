"""One-off migration (2026-12-24): the shipped checkpoints' configs with every key.

Before, DCP and RPMNet left a constructor argument out of ``config()`` while it had its default
(``features``, ``model_radius``, ``context_heads``, ``num_iter_reverse``), so that the configs of
the first checkpoints stayed as they were written, and the first cards' ``train_config`` named
the network ``model`` (now ``surrogate``), as their commands' ``--model`` flag did. Both needed a branch in the code that reads them.
This rewrites each shipped ``.pt`` with the full ``net_config`` of the network it builds (the
same weights, checked to load and to give the same output), and the card's ``net_config`` and
``train_config`` to match; the branches then go.

    python scripts/migrate_checkpoint_configs.py
"""

import json
import re
import sys

import torch

from minireg.checkpoint import CHECKPOINT_DIR, read_pt, save_pt
from minireg.nets import build_surrogate


def main():
    torch.manual_seed(0)
    source, model = torch.randn(1, 64, 3) * 0.05, torch.randn(1, 96, 3) * 0.05
    for path in sorted(CHECKPOINT_DIR.rglob("*.pt")):
        state = read_pt(path)
        old = build_surrogate(state["net"], **state["net_config"]).eval()
        old.load_state_dict(state["state_dict"])
        full = old.config()
        new = build_surrogate(state["net"], **full).eval()
        new.load_state_dict(state["state_dict"])  # strict: the same weights, the same modules
        with torch.no_grad():
            assert torch.equal(old(source, model), new(source, model)), path
        state["net_config"] = full
        save_pt(state, path)
        card_path = path.with_suffix(".json")
        card = json.loads(card_path.read_text())
        card["net_config"] = full
        train = card["train_config"]
        if "model" in train:
            card["train_config"] = {("surrogate" if k == "model" else k): v for k, v in train.items()}
        text = json.dumps(card, indent=1) + "\n"
        while re.search(r'(minireg train[^"]*?) --model ', text):  # the flag's old alias
            text = re.sub(r'(minireg train[^"]*?) --model ', r"\1 --surrogate ", text)
        card_path.write_text(text)
        print(f"{path.relative_to(CHECKPOINT_DIR)}: {sorted(full)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
