import heapq
import math

import numpy as np

from ans_debit.sim.navgrid import NavGridConfig, navgrid_from_scene
from tests.conftest import box_room


def dijkstra(nav, start, res, neighbours=16):
    """Reference geodesic on the cell graph (16-connected: knight moves too), metres."""
    steps = [
        (dr, dc)
        for dr in range(-2, 3)
        for dc in range(-2, 3)
        if (dr or dc) and math.gcd(abs(dr), abs(dc)) == 1 and (neighbours == 16 or max(abs(dr), abs(dc)) == 1)
    ]
    dist = np.full(nav.shape, np.inf)
    dist[start] = 0.0
    pq = [(0.0, start)]
    while pq:
        d, (r, c) = heapq.heappop(pq)
        if d > dist[r, c]:
            continue
        for dr, dc in steps:
            rr, cc = r + dr, c + dc
            if not (0 <= rr < nav.shape[0] and 0 <= cc < nav.shape[1]) or not nav[rr, cc]:
                continue
            # the straight move must stay inside navigable cells (check the cells it passes)
            if max(abs(dr), abs(dc)) == 2 and not nav[r + round(dr / 2 + 0.01 * dr), c + round(dc / 2 + 0.01 * dc)]:
                continue
            nd = d + res * math.hypot(dr, dc)
            if nd < dist[rr, cc]:
                dist[rr, cc] = nd
                heapq.heappush(pq, (nd, (rr, cc)))
    return dist


def bfs_reachable(nav, start):
    seen = np.zeros(nav.shape, bool)
    seen[start] = True
    stack = [start]
    while stack:
        r, c = stack.pop()
        for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < nav.shape[0] and 0 <= cc < nav.shape[1] and nav[rr, cc] and not seen[rr, cc]:
                seen[rr, cc] = True
                stack.append((rr, cc))
    return seen


def test_empty_room_grid_geometry(empty_room):
    g = navgrid_from_scene(empty_room)
    # inner 6 x 4 m, the agent's centre keeps 0.125 m (radius + half a cell) from the walls
    assert abs(g.navigable_area_m2 - (6 - 0.25) * (4 - 0.25)) < 0.6
    assert g.is_navigable(3.0, 2.0) and not g.is_navigable(0.05, 2.0) and not g.is_navigable(-1.0, 2.0)
    assert g.components() == 1


def test_geodesic_equals_straight_line_in_empty_room(empty_room):
    g = navgrid_from_scene(empty_room)
    rng = np.random.default_rng(0)
    for a, b in zip(g.sample_navigable(rng, 20), g.sample_navigable(rng, 20)):
        geo = g.geodesic_distance(a[0], a[1], b[0], b[1])
        eu = math.dist(a, b)
        assert abs(geo - eu) <= 0.02 * eu + 0.03, (a, b, geo, eu)


def test_geodesic_against_dijkstra_around_a_wall():
    # a wall across most of the room forces a detour
    scene = box_room(width=5.0, depth=4.0, obstacles=[((2.4, 0.0, 0.0), (2.6, 2.7, 3.0))])
    g = navgrid_from_scene(scene)
    start = (1.0, 1.0)
    goal = (4.025, 1.025)  # a cell centre, where the graph reference starts
    field = g.geodesic_field(*goal)
    gr, gc = g.spec.world_to_cell(*goal)
    ref = dijkstra(g.navigable, (gr, gc), g.spec.resolution_m)
    reach = np.isfinite(ref)
    assert np.array_equal(np.isfinite(field) & g.navigable, reach)
    # FMM approximates the continuous geodesic; the 16-connected graph overestimates it by up to 2.7%
    far = reach & (ref > 0.5)
    ratio = field[far] / ref[far]
    assert ratio.max() < 1.04 and ratio.min() > 0.965, (ratio.min(), ratio.max())
    d = g.geodesic_distance(*start, *goal)

    # detour around the wall's end (x 2.4-2.6, ends at z = 3.0): between the taut string over the bare
    # corners and the one over corners pushed out by 0.2 m (clearance 0.125 m plus up to a cell of rasterisation)
    def around(k):
        c1, c2 = (2.4 - k, 3.0 + k), (2.6 + k, 3.0 + k)
        return math.dist(start, c1) + math.dist(c1, c2) + math.dist(c2, goal)

    assert around(0.0) < d < around(0.2 / math.sqrt(2)) + 0.03, (d, around(0.0), around(0.2 / math.sqrt(2)))
    assert d > math.dist(start, goal) * 1.5


def test_unreachable_is_inf_and_matches_bfs():
    # a full wall splits the room in two
    scene = box_room(width=5.0, depth=4.0, obstacles=[((2.4, 0.0, 0.0), (2.6, 2.7, 4.0))])
    g = navgrid_from_scene(scene, NavGridConfig(), start=(1.0, 1.0))
    assert not g.is_navigable(4.0, 1.0)  # the other half is not in the start's component
    g2 = navgrid_from_scene(scene, NavGridConfig(), start=(4.0, 1.0))
    assert g2.is_navigable(4.0, 1.0) and not g2.is_navigable(1.0, 1.0)
    field = g.geodesic_field(1.0, 1.0)
    r, c = g.spec.world_to_cell(1.0, 1.0)
    assert np.array_equal(np.isfinite(field), bfs_reachable(g.navigable, (r, c)))


def test_shortest_path_is_navigable_and_as_long_as_the_geodesic(apartment):
    g = apartment.navgrid
    rng = np.random.default_rng(3)
    for a, b in zip(g.sample_navigable(rng, 5), g.sample_navigable(rng, 5)):
        p = g.shortest_path(a[0], a[1], b[0], b[1])
        assert len(p) >= 2 and np.allclose(p[0], a) and np.allclose(p[-1], b)
        assert g.is_navigable(p[:, 0], p[:, 1]).all()
        length = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
        geo = g.geodesic_distance(a[0], a[1], b[0], b[1])
        assert geo - 0.05 <= length <= geo * 1.09 + 0.1, (length, geo)


def test_sampling_is_navigable_and_seeded(apartment):
    g = apartment.navgrid
    p = g.sample_navigable(np.random.default_rng(1), 500)
    assert g.is_navigable(p[:, 0], p[:, 1]).all()
    assert np.array_equal(p, g.sample_navigable(np.random.default_rng(1), 500))


def test_snap_finds_nearest_navigable_cell(empty_room):
    g = navgrid_from_scene(empty_room)
    x, z = g.snap(0.0, 2.0)  # on the wall face
    assert g.is_navigable(x, z) and 0.1 < x < 0.25 and abs(z - 2.0) < 0.05
