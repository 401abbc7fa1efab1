import numpy as np
import pytest

from viz.mapview import CLASSES, PALETTE, colorize, crop_window, map_classes


def test_map_classes_precedence_obstacle_over_free_visited_over_both_frontier_only_on_free():
    explored = np.array([[0, 1, 1, 1, 1, 0]], float)
    obstacle = np.array([[0, 0, 1, 1, 0, 1]], float)
    visited = np.array([[0, 0, 0, 1, 0, 0]], float)
    frontier = np.array([[1, 0, 1, 0, 1, 0]], float)
    got = map_classes(explored, obstacle, visited, frontier)
    name = {c: i for i, c in enumerate(CLASSES)}
    # unknown stays unknown even where the frontier mask is set; an obstacle is never a frontier
    want = [name["unknown"], name["free"], name["obstacle"], name["visited"], name["frontier"], name["obstacle"]]
    assert got.tolist() == [want]
    # probabilities count above 0.5
    assert map_classes(explored * 0.6, obstacle * 0.4, visited * 0.55).tolist() == [[0, 1, 1, 3, 1, 0]]
    assert map_classes(explored * 0.5, obstacle * 0.55, visited * 0.45).tolist() == [[0, 0, 2, 2, 0, 2]]


def test_colorize_uses_the_palette_and_refuses_unknown_classes():
    ids = np.arange(len(CLASSES), dtype=np.uint8).reshape(1, -1)
    rgb = colorize(ids)
    assert [tuple(int(v) for v in px) for px in rgb[0]] == [PALETTE[c] for c in CLASSES]
    with pytest.raises(ValueError, match="not one of"):
        colorize(np.array([[len(CLASSES)]], np.uint8))


def test_palette_colours_are_far_apart():
    """Every class and overlay colour is distinguishable at a glance (and in a screenshot): no two closer
    than 60 in RGB."""
    keys = list(PALETTE)
    for i, a in enumerate(keys):
        for b in keys[i + 1 :]:
            d = np.linalg.norm(np.subtract(PALETTE[a], PALETTE[b]))
            assert d > 60, (a, b, d)


def _reference_box(known, points, margin):
    rows, cols = np.nonzero(known)
    rs = [r for r, _ in points] + list(rows)
    cs = [c for _, c in points] + list(cols)
    return min(rs) - margin, max(rs) + 1 + margin, min(cs) - margin, max(cs) + 1 + margin


@pytest.mark.parametrize("seed", range(40))
def test_crop_window_holds_the_region_in_use_with_its_margin_and_stays_put_while_it_does(seed):
    rng = np.random.default_rng(seed)
    h, w = rng.integers(200, 500, size=2)
    known = np.zeros((h, w), bool)
    r0, c0 = rng.integers(0, h - 40), rng.integers(0, w - 40)
    known[r0 : r0 + rng.integers(1, 60), c0 : c0 + rng.integers(1, 60)] = True
    points = [(float(rng.uniform(0, h)), float(rng.uniform(0, w))) for _ in range(rng.integers(0, 3))]
    margin, min_side, snap = 30, 160, 40
    a0, a1, b0, b1 = crop_window(known, points, margin, min_side, snap)
    assert 0 <= a0 < a1 <= h and 0 <= b0 < b1 <= w
    ref = _reference_box(known, points, margin)
    # holds the box and its margin, clipped to the map
    assert a0 <= max(ref[0], 0) and a1 >= min(ref[1], h) and b0 <= max(ref[2], 0) and b1 >= min(ref[3], w)
    assert a1 - a0 >= min(min_side, h) and b1 - b0 >= min(min_side, w)
    # no bigger than the snapped box (or the minimum side) needs: one snap step of slack on each side
    assert a1 - a0 <= max(ref[1] - ref[0], min_side) + 2 * snap
    # both edges on the snap grid, unless the window was pushed against an edge of the map
    for lo, hi, n in ((a0, a1, h), (b0, b1, w)):
        assert (lo % snap == 0 and hi % snap == 0) or lo == 0 or hi == n, (lo, hi, n)
    # a new known cell well inside the window does not move it
    inner = known.copy()
    inner[(a0 + a1) // 2, (b0 + b1) // 2] = True
    if _reference_box(inner, points, margin) == ref:
        assert crop_window(inner, points, margin, min_side, snap) == (a0, a1, b0, b1)


def test_crop_window_of_an_empty_map_is_centred_and_a_small_map_is_shown_whole():
    empty = np.zeros((400, 400), bool)
    a0, a1, b0, b1 = crop_window(empty, [], 30, 160, 40)
    assert (a0 + a1) / 2 == pytest.approx(200, abs=40) and a1 - a0 >= 160
    small = np.ones((100, 120), bool)
    assert crop_window(small, [], 30, 160, 40) == (0, 100, 0, 120)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_belief_contours_outline_the_blocks_at_or_above_each_level(seed):
    """Against the definition: every polyline vertex is the centre of a border block (at or above the
    level, with a 4-neighbour below it or off the grid), every border block lies on some polyline, and a
    region one block wide is drawn as its bounds."""
    from viz.mapview import belief_contours

    rng = np.random.default_rng(seed)
    h, w, k = 57, 64, 2
    yy, xx = np.mgrid[0:h, 0:w]
    mass = np.zeros((h, w), np.float32)
    for _ in range(4):
        cy, cx, s, a = rng.uniform(0, h), rng.uniform(0, w), rng.uniform(2, 8), rng.uniform(0.3, 1)
        mass += a * np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / (2 * s * s))
    peak = float(mass.max()) * 1.1  # the whole map's peak may lie outside the crop
    out = belief_contours(mass, peak, levels=(0.25, 0.5, 0.75), cells=k)
    assert {lvl for lvl, _ in out} <= {0.25, 0.5, 0.75} and out
    H, W = -(-h // k), -(-w // k)
    coarse = np.zeros((H, W))
    for i in range(H):
        for j in range(W):
            coarse[i, j] = mass[i * k : (i + 1) * k, j * k : (j + 1) * k].max() / peak
    for level in (0.25, 0.5, 0.75):
        inside = coarse >= level
        padded = np.pad(inside, 1)
        border = inside & ~(padded[:-2, 1:-1] & padded[2:, 1:-1] & padded[1:-1, :-2] & padded[1:-1, 2:])
        lines = [xy for lvl, xy in out if lvl == level]
        assert bool(lines) == bool(inside.any())
        covered = np.zeros_like(border)
        for xy in lines:
            assert (xy[0] == xy[-1]).all()
            if (xy % k == 0).all():  # a one-block-wide region: its bounds
                (x0, y0), (x1, y1) = xy.min(0) / k, xy.max(0) / k
                blocks = inside[int(y0) : int(y1), int(x0) : int(x1)]
                assert blocks.all() and min(blocks.shape) == 1
                covered[int(y0) : int(y1), int(x0) : int(x1)] = True
                continue
            ij = xy[:, ::-1] / k - 0.5
            assert np.allclose(ij, np.round(ij)) and border[tuple(np.round(ij).astype(int).T)].all()
            for a, b in zip(ij, ij[1:]):  # the blocks along each straight run
                n = int(np.abs(b - a).max())
                for t in range(n + 1):
                    covered[tuple(np.round(a + (b - a) * t / max(n, 1)).astype(int))] = True
        assert (covered == border).all(), level
    assert belief_contours(mass, 0.0) == [] and belief_contours(np.zeros((0, 0)), 1.0) == []
