"""A recording as a new user sees it: rerun's web viewer in headless Chromium (``viz.webview``).

Marked ``browser`` (not in the default run): set up with ``bash scripts/setup-browser.sh`` (Debian's
chromium and the playwright package, no browser download), run with ``.venv/bin/python -m pytest -m browser``
(about 3 minutes here). ``ANS_DEBIT_SCREENSHOTS=DIR`` keeps the screenshots.
"""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from viz.mapview import PALETTE
from viz.recorder import MODE_COLORS

pytestmark = pytest.mark.browser

W, H = 1600, 900
LANE_ALPHA = 0.78  # the state lanes are drawn at this opacity over the panel's white


def _record_and_shoot(tmp, flags, check, shots_of):
    """Run one episode with ``flags`` and record it, ``check`` its episode record, then scrub the web viewer
    to each ``(key, step, file name)`` of ``shots_of(record)`` and screenshot it; ``ANS_DEBIT_SCREENSHOTS=DIR``
    keeps the screenshots."""
    from viz.webview import BrowserMissing, WebViewer, require_browser

    try:
        require_browser()
    except BrowserMissing as e:
        pytest.fail(str(e))  # asked for on purpose: a missing browser is a failure, not a skip
    argv = [sys.executable, "-m", "ans_debit.cli", "run", "--episodes", "1", *flags]
    p = subprocess.run([*argv, "--out", str(tmp / "r"), "--rrd", str(tmp / "rec")], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    record = json.loads((tmp / "r" / "episodes.jsonl").read_text().splitlines()[0])
    check(record)
    shots, names = {}, []
    with WebViewer(tmp / "rec" / "episode-000.rrd", W, H) as v:
        for key, step, name in shots_of(record):
            v.step(step)
            shots[key] = v.screenshot(tmp / name)
            names.append(name)
    keep = os.environ.get("ANS_DEBIT_SCREENSHOTS")
    if keep:
        os.makedirs(keep, exist_ok=True)
        for name in names:
            shutil.copy(tmp / name, keep)
    return record, shots


@pytest.fixture(scope="module")
def viewer(tmp_path_factory):
    # DEBiT (the default perception, so the cross-attention panel is filled) passes T = 0.25 some steps in
    # on this episode: the recording holds both explore and seek
    flags = ["--max-steps", "60", "--mapper", "depth", "--pose", "gt", "--threshold", "0.25"]

    def check(record):
        assert record["switch_step"] is not None and record["steps"] - 1 - record["switch_step"] >= 3, record

    def shots_of(record):
        return [(s, s, f"step-{s:03d}.png") for s in (2, record["switch_step"], record["steps"] - 1)]

    return _record_and_shoot(tmp_path_factory.mktemp("browser"), flags, check, shots_of)


@pytest.fixture(scope="module")
def evidence_viewer(tmp_path_factory):
    """The evidence rule with the look before STOP demanding an impossible distance (as in test_viz): the
    oracle's sightings build a belief, and every arrival is rejected and marked; a step after the switch and
    the last step are shot."""
    flags = ["--max-steps", "150", "--mapper", "gt", "--pose", "gt", "--perception", "oracle", "--threshold", "0.2"]
    flags += ["--set", "agent.switch.rule=evidence", "--set", "agent.switch.confirm_stop=true"]
    flags += ["--set", "agent.switch.confirm_distance_m=0.001", "--set", "agent.switch.confirm_ratio=1"]

    def check(record):
        assert record["rejected_places"] >= 1, record

    def shots_of(record):
        return [
            ("seen", record["switch_step"] + 1, "evidence-seen.png"),
            ("last", record["steps"] - 1, "evidence-last.png"),
        ]

    return _record_and_shoot(tmp_path_factory.mktemp("browser-evidence"), flags, check, shots_of)


def _crop(img, rect, inset=6):
    x0, y0, x1, y1 = rect
    return img[y0 + inset : y1 - inset, x0 + inset : x1 - inset].astype(int)


def _near(a, rgb, tol):
    return np.abs(a - np.array(rgb)).max(-1) <= tol


def _panels():
    from viz.webview import panels

    return panels(W, H)


def test_every_panel_shows_something_at_every_scrubbed_step(viewer):
    _, shots = viewer
    for step, img in shots.items():
        for name, rect in _panels().items():
            a = _crop(img, rect)
            flat = a.reshape(-1, 3)
            vals, counts = np.unique(flat, axis=0, return_counts=True)
            bg = vals[counts.argmax()]
            differ = (np.abs(flat - bg).max(-1) > 30).mean()
            assert a.std() > 8 and differ > 0.02, (step, name, float(a.std()), float(differ))


def test_scrubbing_shows_other_steps(viewer):
    _, shots = viewer
    steps = sorted(shots)
    p = _panels()
    for a, b in zip(steps, steps[1:]):
        for name in ("observation", "map", "scene"):
            diff = np.abs(_crop(shots[a], p[name]) - _crop(shots[b], p[name])).max(-1) > 30
            assert diff.mean() > 0.01, (name, a, b)


def test_the_map_panels_are_drawn_in_the_palette(viewer):
    _, shots = viewer
    p = _panels()
    for step, img in shots.items():
        m = _crop(img, p["map"])
        share = {k: _near(m, PALETTE[k], 10).mean() for k in ("unknown", "free", "obstacle", "frontier")}
        # the agent's map: mostly unknown at first, with explored free cells and obstacles in the palette's
        # colours (the viewer's own class colours would be saturated and match none of them)
        assert share["unknown"] > 0.2 and share["free"] > 0.01 and share["obstacle"] > 0.0005, (step, share)
        t = _crop(img, p["true_map"])
        true_share = _near(t, PALETTE["free"], 10).mean() + _near(t, PALETTE["obstacle"], 10).mean()
        assert true_share > 0.5, (step, true_share)
        # the true goal is drawn on both maps
        assert _near(m, PALETTE["goal"], 25).sum() > 20 and _near(t, PALETTE["goal"], 25).sum() > 20, step


def test_the_3d_view_starts_on_the_agent(viewer):
    _, shots = viewer
    x0, y0, x1, y1 = _panels()["scene"]
    w, h = x1 - x0, y1 - y0
    centre = (x0 + w // 4, y0 + h // 4, x1 - w // 4, y1 - h // 4)
    for step, img in shots.items():
        red = _near(_crop(img, centre, 0), PALETTE["agent"], 40).sum()
        assert red > 40, (step, int(red))  # the agent's marker (and its trajectory) in the middle of the view
        green = _near(_crop(img, (x0, y0, x1, y1)), PALETTE["goal"], 40).sum()
        assert green > 20, (step, int(green))  # the true goal (2.9 m away) in view too


def test_the_plots_and_the_mode_lanes(viewer):
    record, shots = viewer
    p = _panels()
    img = shots[max(shots)]
    vis = _crop(img, p["visibility"])
    assert _near(vis, (60, 110, 230), 40).sum() > 200 and _near(vis, (230, 140, 0), 40).sum() > 200
    dist = _crop(img, p["distance"])
    assert _near(dist, PALETTE["goal"], 40).sum() > 200

    def lane(mode):
        c = MODE_COLORS[mode] >> 8
        rgb = np.array([(c >> 16) & 255, (c >> 8) & 255, c & 255])
        return LANE_ALPHA * rgb + (1 - LANE_ALPHA) * 255

    mode = _crop(img, p["mode"])
    assert _near(mode, lane("explore"), 20).sum() > 500 and _near(mode, lane("seek"), 20).sum() > 100


def test_the_goal_belief_and_the_rejected_places_are_drawn_over_a_visible_map(viewer, evidence_viewer):
    """The evidence rule's layer: a step after the switch, the belief's iso-lines in the goal-estimate colour
    around the estimate (well more of that colour than the paper rule's estimate marker and label alone
    draw at its switch); at the end, the rejected places' brown marks; the map seen under them."""
    _, shots = evidence_viewer
    paper_record, paper = viewer
    rect = _panels()["map"]
    yellow = _near(_crop(shots["seen"], rect), PALETTE["goal_estimate"], 40).sum()
    marker = _near(_crop(paper[paper_record["switch_step"]], rect), PALETTE["goal_estimate"], 40).sum()
    assert yellow > 250 and yellow > 1.5 * max(marker, 1), (int(yellow), int(marker))
    last = _crop(shots["last"], rect)
    assert _near(last, PALETTE["rejected"], 30).sum() > 30
    share = {k: _near(last, PALETTE[k], 10).mean() for k in ("unknown", "free", "obstacle")}
    assert share["unknown"] > 0.02 and share["free"] > 0.005 and share["obstacle"] > 0.1, share
