"""Screenshot every meshcat scene committed in the notebooks, as a browser shows it (not CI).

Usage: `apt-get install -y chromium`, then `python scripts/screenshot_scenes.py [NN ...]
[--out DIR] [--at-ms 8000] [--min-fill 0.6]` (NN: notebook prefixes, default all); writes
DIR/<notebook>_scene<k>.png (default DIR: /tmp/minireg-scenes) and prints each path with the
fraction of the image's width and height that the scene's drawing fills (:func:`fill_fraction`:
the bounding box of the pixels that differ from the background; meshcat's control panel is
hidden for the screenshot, since it is no part of the scene). Exits with status 1 when a
screenshot fills less than `--min-fill` of both its width and its height (0 skips the check).
Animated scenes (`minireg.scene.meshcat_trajectory_html`) play on load: `--at-ms 500,2000,8000`
shoots each scene after each of these (virtual) times, as DIR/<notebook>_scene<k>_<ms>ms.png.
"""

import argparse
import html
import json
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
SRCDOC = re.compile(r'<iframe srcdoc="([^"]*)"')
HIDE_CONTROLS = "<style>.dg.main { display: none !important; }</style>"  # dat.GUI panel


def committed_scenes(notebook):
    """The meshcat pages embedded in ``notebook``'s outputs (by ``minireg.scene.show_html``)."""
    cells = json.loads(notebook.read_text())["cells"]
    pages = []
    for cell in cells:
        for output in cell.get("outputs", []):
            text = "".join(output.get("data", {}).get("text/html", []))
            pages += [html.unescape(m) for m in SRCDOC.findall(text) if "MeshCat" in m]
    return pages


def fill_fraction(rgb, tol=16):
    """How much of an image its drawing fills: the bounding box of the non-background pixels.

    The background of each row is the colour of its first or of its last pixel, whichever more
    of the row's pixels match (a plain background, or a gradient from top to bottom such as
    meshcat's default sky, survives a drawing that reaches one end of the row); a pixel is drawn
    when it differs from its row's background by more than ``tol`` in some channel.

    Args:
        rgb: ``(H, W, 3)`` or ``(H, W, 4)`` image, uint8 (an alpha channel is ignored).
        tol: ``>= 0``, the largest channel difference still counted as background, in 0..255.
    Returns:
        ``(width, height)``: the box's width over ``W`` and its height over ``H``, each in
        ``[0, 1]``; ``(0.0, 0.0)`` for an image with nothing drawn.
    """
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or min(img.shape[:2]) == 0:
        raise ValueError(f"'rgb' must be an (H, W, 3) or (H, W, 4) image, got {img.shape}")
    img = img[..., :3].astype(np.int16)
    ends = img[:, [0, -1]]                                            # (H, 2, 3) candidates
    differs = np.abs(img[:, :, None] - ends[:, None]).max(-1) > tol   # (H, W, 2)
    background = (~differs).sum(1).argmax(-1)                         # (H,) the end matched more
    drawn = np.take_along_axis(differs, background[:, None, None], axis=2)[..., 0]   # (H, W)
    if not drawn.any():
        return 0.0, 0.0
    rows, cols = np.flatnonzero(drawn.any(1)), np.flatnonzero(drawn.any(0))
    return (cols[-1] - cols[0] + 1) / img.shape[1], (rows[-1] - rows[0] + 1) / img.shape[0]


def screenshot(page, png, size, browser, at_ms=8000):
    """Render ``page`` (an HTML string) with headless Chromium's software WebGL into ``png``,
    ``at_ms`` milliseconds of virtual time after it starts loading, meshcat's control panel
    hidden."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.html"
        path.write_text(page.replace("</head>", HIDE_CONTROLS + "</head>", 1))
        cmd = [browser, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
               "--enable-unsafe-swiftshader", "--hide-scrollbars", f"--window-size={size}",
               f"--virtual-time-budget={int(at_ms)}", f"--user-data-dir={tmp}/profile",
               f"--screenshot={png}", path.as_uri()]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    if done.returncode != 0 or not png.is_file():
        raise RuntimeError(f"{browser} failed on {png.name}: {done.stderr.strip()[-500:]}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/minireg-scenes"))
    parser.add_argument("--size", default="800,360", help="window width,height in pixels")
    parser.add_argument("--browser", default="chromium")
    parser.add_argument("only", nargs="*", help="notebook name prefixes (e.g. 03 04); default: all")
    parser.add_argument("--at-ms", default="8000",
                        help="comma-separated virtual times in ms, one screenshot each")
    parser.add_argument("--min-fill", type=float, default=0.6,
                        help="fail when a scene fills less than this fraction of both the width "
                             "and the height (0: no check)")
    args = parser.parse_args(argv)
    try:
        times = [int(v) for v in args.at_ms.split(",")]
    except ValueError:
        sys.exit(f"--at-ms must be comma-separated whole milliseconds, got '{args.at_ms}'")
    if not times or min(times) <= 0:
        sys.exit(f"--at-ms must list times > 0, got '{args.at_ms}'")
    if shutil.which(args.browser) is None:
        sys.exit(f"'{args.browser}' not found: apt-get install -y chromium (or pass --browser)")
    args.out.mkdir(parents=True, exist_ok=True)
    notebooks = [nb for nb in sorted((ROOT / "notebooks").glob("*.ipynb"))
                 if not args.only or nb.stem.startswith(tuple(args.only))]
    if not notebooks:
        sys.exit(f"no notebook in {ROOT / 'notebooks'} starts with any of {args.only}")
    too_small = []
    for notebook in notebooks:
        for k, page in enumerate(committed_scenes(notebook)):
            for at_ms in times:
                suffix = "" if len(times) == 1 else f"_{at_ms}ms"
                png = args.out / f"{notebook.stem}_scene{k}{suffix}.png"
                screenshot(page, png, args.size, args.browser, at_ms)
                width, height = fill_fraction(np.asarray(Image.open(png).convert("RGB")))
                small = max(width, height) < args.min_fill
                too_small += [png.name] if small else []
                print(f"{png}  fills {width:.0%} of the width, {height:.0%} of the height"
                      + (f"  < {args.min_fill:.0%}" if small else ""))
    if too_small:
        print(f"{len(too_small)} screenshot(s) fill less than {args.min_fill:.0%} of both the "
              f"width and the height: {', '.join(too_small)}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
