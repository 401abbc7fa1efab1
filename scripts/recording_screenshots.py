"""Screenshots of a recording in rerun's web viewer (headless Chromium), as shown in the README.

    bash scripts/setup-browser.sh
    .venv/bin/python scripts/recording_screenshots.py REC/episode-024.rrd --steps 8,24,46 --out docs/figures/rerun

writes OUT-step-NNN.png per step (1600 x 900) and OUT-panels.png: the first step's screenshot with each
panel outlined and numbered as in the README's panel table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PANEL_ORDER = [
    "map",
    "true_map",
    "visibility",
    "distance",
    "mode",
    "observation",
    "goal",
    "attention",
    "episode",
    "scene",
    "log",
]


def main() -> int:
    import cv2

    from viz.webview import WebViewer, panels

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd")
    ap.add_argument("--steps", required=True, help="comma list of steps to scrub to")
    ap.add_argument("--out", required=True, help="path prefix of the PNGs")
    ap.add_argument("--width", type=int, default=1600)
    ap.add_argument("--height", type=int, default=900)
    a = ap.parse_args()
    steps = [int(s) for s in a.steps.split(",") if s.strip()]
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with WebViewer(a.rrd, a.width, a.height) as v:
        print(f"loaded in {v.loaded_after_s:.0f} s")
        for s in steps:
            v.step(s)
            p = out.with_name(f"{out.name}-step-{s:03d}.png")
            v.screenshot(p)
            print(f"wrote {p}")
    img = cv2.imread(str(out.with_name(f"{out.name}-step-{steps[0]:03d}.png")))
    rects = panels(a.width, a.height)
    for i, name in enumerate(PANEL_ORDER, 1):
        x0, y0, x1, y1 = rects[name]
        cv2.rectangle(img, (x0 + 2, y0 + 2), (x1 - 2, y1 - 2), (40, 40, 230), 3)
        cv2.circle(img, (x0 + 24, y0 + 24), 17, (40, 40, 230), -1)
        cv2.putText(img, str(i), (x0 + 14 - 6 * (i >= 10), y0 + 32), cv2.FONT_HERSHEY_SIMPLEX, 0.75, (255, 255, 255), 2)
    p = out.with_name(f"{out.name}-panels.png")
    cv2.imwrite(str(p), img)
    print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
