"""Screenshot every meshcat scene committed in the notebooks, as a browser shows it (not CI).

Usage: `apt-get install -y chromium`, then `python scripts/screenshot_scenes.py [NN ...]
[--out DIR] [--at-ms 8000]` (NN: notebook prefixes, default all); writes DIR/<notebook>_scene<k>.png (default DIR: /tmp/minireg-scenes) and prints
each path. Animated scenes (`minireg.scene.meshcat_trajectory_html`) play on load: `--at-ms
500,2000,8000` shoots each scene after each of these (virtual) times, as
DIR/<notebook>_scene<k>_<ms>ms.png.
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

ROOT = Path(__file__).resolve().parents[1]
SRCDOC = re.compile(r'<iframe srcdoc="([^"]*)"')


def committed_scenes(notebook):
    """The meshcat pages embedded in ``notebook``'s outputs (by ``minireg.scene.show_html``)."""
    cells = json.loads(notebook.read_text())["cells"]
    pages = []
    for cell in cells:
        for output in cell.get("outputs", []):
            text = "".join(output.get("data", {}).get("text/html", []))
            pages += [html.unescape(m) for m in SRCDOC.findall(text) if "MeshCat" in m]
    return pages


def screenshot(page, png, size, browser, at_ms=8000):
    """Render ``page`` (an HTML string) with headless Chromium's software WebGL into ``png``,
    ``at_ms`` milliseconds of virtual time after it starts loading."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.html"
        path.write_text(page)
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
    for notebook in notebooks:
        for k, page in enumerate(committed_scenes(notebook)):
            for at_ms in times:
                suffix = "" if len(times) == 1 else f"_{at_ms}ms"
                png = args.out / f"{notebook.stem}_scene{k}{suffix}.png"
                screenshot(page, png, args.size, args.browser, at_ms)
                print(png)


if __name__ == "__main__":
    main()
