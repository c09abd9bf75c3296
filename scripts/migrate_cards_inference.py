"""One-off migration (2026-12-24): each shipped card's inference settings into one ``"inference"``.

Before, a card said how to run its checkpoint in three places, read with fallbacks: the
``inference_points`` chosen on val (else the training ``points``), ``inference_schedule``'s
``kind`` and, for the reverse steps, the ``.pt``'s ``diffusion.inference_steps`` for a
``diffusion``-mode card (one call otherwise). This writes the same settings as one
:class:`~minireg.inference_config.InferenceConfig` entry, their notes joined in its ``note``, and
drops the two old keys; ``points`` stays (what the network trained with). Every registrar the
new reader builds has the settings the old one built: the script checks it before writing.

    python scripts/migrate_cards_inference.py            # rewrite the cards in place
    python scripts/migrate_cards_inference.py --check    # only say what would change
"""

import argparse
import json
import sys

from minireg.checkpoint import CHECKPOINT_DIR, read_checkpoint
from minireg.diffusion import DiffusionConfig
from minireg.inference_config import InferenceConfig


def old_settings(card, diffusion):
    """The settings the pre-InferenceConfig reader gave this card."""
    points = card.get("inference_points") or card.get("points") or {}
    schedule = (card.get("inference_schedule") or {}).get("kind")
    steps = diffusion.inference_steps if card.get("mode") == "diffusion" else 1
    return InferenceConfig(steps=steps, schedule=schedule, n_source=points.get("n_source"),
                           n_model=points.get("n_model"))


def migrated(card, diffusion):
    """``card`` with one ``"inference"`` entry in place of ``inference_points`` and
    ``inference_schedule`` (the entry sits where the first of them sat, else after ``points``)."""
    settings = old_settings(card, diffusion)
    notes = [f"{key}: {card[key]['note']}" for key in ("inference_points", "inference_schedule")
             if isinstance(card.get(key), dict) and card[key].get("note")]
    entry = settings.to_card("; ".join(notes) or None)
    out = {}
    for key, value in card.items():
        if key in ("inference_points", "inference_schedule"):
            out.setdefault("inference", entry)
            continue
        out[key] = value
        if key == "points" and not any(k in card for k in ("inference_points", "inference_schedule")):
            out["inference"] = entry
    out.setdefault("inference", entry)
    assert InferenceConfig.from_card(out, diffusion) == settings, card.get("name")
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.partition("\n")[0])
    parser.add_argument("--check", action="store_true", help="print only; write nothing")
    args = parser.parse_args(argv)
    for path in sorted(CHECKPOINT_DIR.rglob("*.json")):
        card = json.loads(path.read_text())
        if "inference" in card:
            print(f"{path.relative_to(CHECKPOINT_DIR)}: already migrated")
            continue
        diffusion = DiffusionConfig(**read_checkpoint(path.with_suffix(".pt"))["diffusion"])
        new = migrated(card, diffusion)
        print(f"{path.relative_to(CHECKPOINT_DIR)}: inference = "
              f"{ {k: v for k, v in new['inference'].items() if k != 'note'} }")
        if not args.check:
            path.write_text(json.dumps(new, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
