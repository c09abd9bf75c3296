"""A checkpoint grown again by its recipe, scored beside the shipped one on the same pairs.

    python tests/benchmarks/bench_regrow.py synth/diff-dcp runs/synth/diff-dcp/diff-dcp.pt
    python tests/benchmarks/bench_regrow.py tudl/diff-dcp OUT/diff-dcp.pt --splits val

For each split (val first, then test): the four Table 1 fractions of both checkpoints, each run
as its Table 1 row runs it (its card's points, steps and inference schedule), and the paired
bootstrap interval of each difference (regrown minus shipped). Issue 30 asks that they agree
within that interval. Results go to ``results/regrow_<recipe>.json`` and are printed.
"""

import argparse
import json
from pathlib import Path

from rows import THRESHOLDS

from minireg.data.datasets import RENDERS, get_dataset
from minireg.evaluate import evaluate
from minireg.experiments import SHIPPED, shipped_methods
from minireg.metrics import paired_bootstrap
from minireg.recipes import get_recipe

RESULTS = Path(__file__).parent / "results"


def _row(recipe):
    """The Table 1 row whose shipped checkpoint the recipe grows (``Diff-DCP`` for diff-dcp)."""
    stem = Path(recipe.checkpoint).name
    rows = [row for row, name in SHIPPED.items() if name == stem]
    if not rows:
        raise SystemExit(f"{recipe.name}: {stem} is not a Table 1 row ({list(SHIPPED.values())})")
    return rows[0]


def compare(name, regrown, splits, progress=False):
    recipe = get_recipe(name)
    row, entry = _row(recipe), get_dataset(RENDERS[recipe.data])
    folder = str(Path(recipe.checkpoint).parent) if "/" in recipe.checkpoint else ""
    shipped, _ = shipped_methods([row], folder=folder)
    mine, _ = shipped_methods([row], folder=folder, checkpoints={row: regrown})
    methods = {"shipped": shipped[row], "regrown": mine[row]}
    out = {"recipe": name, "row": row, "regrown": str(regrown), "splits": {}}
    for split in splits:
        samples = list(entry.pairs(split).samples)
        result = evaluate(methods, samples, progress=progress)
        block = {m: {k: round(result.summary(m)[k], 4) for k in THRESHOLDS} for m in methods}
        block["regrown - shipped"] = {}
        for key, (field, threshold, _) in THRESHOLDS.items():
            b = paired_bootstrap(result.values("shipped", field), result.values("regrown", field),
                                 threshold)
            block["regrown - shipped"][key] = {k: round(v, 4) if isinstance(v, float) else v
                                               for k, v in b.items()}
        out["splits"][split] = {"pairs": len(samples), **block}
    return out


def _print(out):
    titles = [label for _, _, label in THRESHOLDS.values()]
    print(f"{out['recipe']} ({out['row']}): regrown {out['regrown']} against the shipped one")
    for split, block in out["splits"].items():
        print(f"  {split} ({block['pairs']} pairs): {' / '.join(titles)}")
        for m in ("shipped", "regrown"):
            print(f"    {m:<8} " + " / ".join(f"{block[m][k]:.3f}" for k in THRESHOLDS))
        d = block["regrown - shipped"]
        print("    diff     " + " / ".join(
            f"{d[k]['diff']:+.3f} ({d[k]['low']:+.3f}..{d[k]['high']:+.3f})" for k in THRESHOLDS))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recipe", help="the recipe's name (minireg train --list-recipes)")
    ap.add_argument("regrown", help="the checkpoint minireg train --recipe wrote")
    ap.add_argument("--splits", nargs="+", default=["val", "test"], choices=["val", "test"])
    args = ap.parse_args()
    out = compare(args.recipe, args.regrown, args.splits, progress=False)
    _print(out)
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"regrow_{args.recipe.replace('/', '_')}.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"saved {path}")


if __name__ == "__main__":
    main()
