"""Regenerate the README's viewer screenshots: docs/screenshots/default.png and fig4.png.

    .venv/bin/python scripts/screenshots.py [--outdir docs/screenshots] [--width 1280]

Runs the default simulation (`pneuseal simulate --rrd`) and `pneuseal reproduce fig4 --rrd`,
opens each recording in the real Rerun viewer, headless (pneuseal_mj.rerun.viewer; needs
mesa-vulkan-drivers: `bash scripts/setup.sh --viewer`), and saves the screenshots downscaled
to --width pixels with a 256-colour palette (octree: it keeps the few saturated series
colours that a median cut merges into grey), so that they stay small in the repository.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

from PIL import Image

from pneuseal_mj import cli
from pneuseal_mj.rerun.viewer import Viewer

ROOT = Path(__file__).resolve().parent.parent


def shrink(src, dst, width):
    img = Image.open(src).convert("RGB")
    img = img.resize((width, round(img.height * width / img.width)), Image.LANCZOS)
    img.quantize(256, method=Image.Quantize.FASTOCTREE).save(dst, optimize=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--outdir", default=str(ROOT / "docs" / "screenshots"))
    ap.add_argument("--width", type=int, default=1280, help="width of the saved PNGs [px]")
    args = ap.parse_args(argv)
    out = Path(args.outdir)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if cli.main(["simulate", "--rrd", str(tmp / "default.rrd"), "--quiet"]) != 0:
            return 1
        if cli.main(["reproduce", "fig4", "--outdir", str(tmp / "fig4"), "--rrd", str(tmp)]) != 0:
            return 1
        with Viewer() as viewer:
            for name in ("default", "fig4"):
                t0 = time.perf_counter()
                png = viewer.screenshot(tmp / f"{name}.rrd", tmp / f"{name}.png")
                shrink(png, out / f"{name}.png", args.width)
                print(f"{out / f'{name}.png'} ({time.perf_counter() - t0:.1f} s in the viewer)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
