"""Download a BOP dataset the paper uses, from the official BOP hosting.

    python data_scripts/download_bop.py --dataset tudl --root ~/data/bop
    python data_scripts/download_bop.py --dataset lmo --parts base test_bop19 models
    python data_scripts/download_bop.py --dataset lm --models-only   # models/obj_*.ply + info

Thin CLI over :func:`minireg.data.download.download_bop` (resumable, verified, atomic) and, for
``--models-only``, :func:`minireg.data.download.download_bop_models`.
"""

import argparse
import sys

from minireg.data.download import (
    DEFAULT_BASE_URL,
    FLAT_TEMPLATE,
    HF_TEMPLATE,
    PLANS,
    download_bop,
    download_bop_models,
)
from minireg.data.fetch import DownloadError


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, choices=sorted(PLANS))
    ap.add_argument("--root", default=None, help="parent folder of the datasets (default: "
                    "$MINIREG_DATA_DIR or ~/.cache/minireg)")
    ap.add_argument("--base-url", default=DEFAULT_BASE_URL)
    ap.add_argument("--flat", action="store_true",
                    help=f"URLs like {FLAT_TEMPLATE} (older BOP host) instead of {HF_TEMPLATE}")
    which = ap.add_mutually_exclusive_group()
    which.add_argument("--parts", nargs="+", default=None,
                       help="subset of: base models test_bop19 train_real train_pbr")
    which.add_argument("--models-only", action="store_true",
                       help="only the object models (models/obj_*.ply, models_info.json); "
                       "for lmo, LM's models into ROOT/lm/models")
    ap.add_argument("--keep-archives", action="store_true")
    ap.add_argument("--retries", type=int, default=3)
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)
    options = {"base_url": args.base_url, "keep_archives": args.keep_archives,
               "url_template": FLAT_TEMPLATE if args.flat else HF_TEMPLATE,
               "progress": not args.quiet, "retries": args.retries}
    try:
        if args.models_only:
            path = download_bop_models(args.dataset, args.root, **options)
        else:
            path = download_bop(args.dataset, args.root, parts=args.parts, **options)
    except (DownloadError, ValueError) as e:
        sys.exit(f"error: {e}")
    print(path)


if __name__ == "__main__":
    main()
