"""Screenshot every meshcat scene committed in the notebooks, as a browser shows it (not CI).

Usage: `apt-get install -y chromium`, then `python scripts/screenshot_scenes.py [--out DIR]`;
writes DIR/<notebook>_scene<k>.png (default DIR: /tmp/minireg-scenes) and prints each path.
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
    """The meshcat pages embedded in ``notebook``'s outputs (by ``minireg.viz.show_html``)."""
    cells = json.loads(notebook.read_text())["cells"]
    pages = []
    for cell in cells:
        for output in cell.get("outputs", []):
            text = "".join(output.get("data", {}).get("text/html", []))
            pages += [html.unescape(m) for m in SRCDOC.findall(text) if "MeshCat" in m]
    return pages


def screenshot(page, png, size, browser):
    """Render ``page`` (an HTML string) with headless Chromium's software WebGL into ``png``."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.html"
        path.write_text(page)
        cmd = [browser, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
               "--enable-unsafe-swiftshader", "--hide-scrollbars", f"--window-size={size}",
               "--virtual-time-budget=8000", f"--user-data-dir={tmp}/profile",
               f"--screenshot={png}", path.as_uri()]
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    if done.returncode != 0 or not png.is_file():
        raise RuntimeError(f"{browser} failed on {png.name}: {done.stderr.strip()[-500:]}")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/minireg-scenes"))
    parser.add_argument("--size", default="800,360", help="window width,height in pixels")
    parser.add_argument("--browser", default="chromium")
    args = parser.parse_args(argv)
    if shutil.which(args.browser) is None:
        sys.exit(f"'{args.browser}' not found: apt-get install -y chromium (or pass --browser)")
    args.out.mkdir(parents=True, exist_ok=True)
    for notebook in sorted((ROOT / "notebooks").glob("*.ipynb")):
        for k, page in enumerate(committed_scenes(notebook)):
            png = args.out / f"{notebook.stem}_scene{k}.png"
            screenshot(page, png, args.size, args.browser)
            print(png)


if __name__ == "__main__":
    main()
