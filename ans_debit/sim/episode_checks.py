"""Checks of episode files where they enter (``ans-debit run --episodes-file``, ``episodes validate``).

Every problem names the file, the episode id and the field. Two stages:

File checks (no scene needed), per entry: the entry parses (``Episode.from_habitat``); positions are
three finite numbers; rotations are four finite numbers with a non-zero norm; a stored
``geodesic_distance`` is a finite positive number; episode ids are unique within a scene (habitat's
ids repeat across scenes); the file's task matches the one asked for (Instance-ImageNav episodes carry
``goals[0].object_id``, ImageNav episodes do not).

Scene checks, per episode, on the scene it names:

- the start is on the scene's floor (within ``floor_tolerance_m`` in height) and on navigable floor
  (within ``position_tolerance_m`` of a navigable cell; the environment snaps it there);
- the goal is within the scene's bounds. ImageNav goals are points on habitat's navmesh (its generator
  samples them there), so a goal inside an obstacle or off the floor is refused. Instance-ImageNav goals
  are objects: the object (``object_id``) must exist in the scene, and the goal camera position must be on
  navigable floor as for ImageNav; the object's own footprint is an obstacle, as in habitat's data;
- the geodesic distance recomputed on the scene (what SPL uses) matches the file's ``geodesic_distance``
  within ``max(tol_m, tol_rel * d)``, and the goal is reachable from the start.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import NamedTuple

from .episodes import Episode, EpisodeFileError, object_footprint, read_episode_items


class Problem(NamedTuple):
    """One problem of one episode (``episode_id`` None for the whole file)."""

    file: str
    episode_id: str | None
    field: str
    message: str

    def __str__(self) -> str:
        if self.episode_id is None:
            return self.message if self.field == "file" else f"{self.file}: {self.field}: {self.message}"
        return f"{self.file}: episode {self.episode_id}: {self.field}: {self.message}"


def _finite_list(v, n: int) -> bool:
    try:
        vals = [float(x) for x in v]
    except (TypeError, ValueError):
        return False
    return len(vals) == n and all(math.isfinite(x) for x in vals)


def entry_problems(d, where: str, file: str) -> list[Problem]:
    """Problems of one raw entry that parsing alone would report only one at a time."""
    if not isinstance(d, dict):
        return [Problem(file, None, where, f"an episode must be a JSON object, not {type(d).__name__}")]
    eid = str(d.get("episode_id", where))
    out = []
    goals = d.get("goals")
    g0 = goals[0] if isinstance(goals, list) and goals and isinstance(goals[0], dict) else {}
    for fld, val, n in (
        ("start_position", d.get("start_position"), 3),
        ("goals[0].position", g0.get("position"), 3),
        ("start_rotation", d.get("start_rotation"), 4),
        ("goals[0].rotation", g0.get("rotation", [0, 0, 0, 1]), 4),
    ):
        what = "[x, y, z]" if n == 3 else "a quaternion [x, y, z, w]"
        if val is None:
            out.append(Problem(file, eid, fld, f"is missing; expected {what}"))
        elif not _finite_list(val, n):
            out.append(Problem(file, eid, fld, f"{val!r} is not {n} finite numbers ({what})"))
        elif n == 4 and math.sqrt(sum(float(x) ** 2 for x in val)) < 1e-6:
            out.append(Problem(file, eid, fld, f"{val!r} has zero norm; a rotation needs a unit quaternion"))
    geo = (d.get("info") or {}).get("geodesic_distance") if isinstance(d.get("info") or {}, dict) else None
    if geo is not None:
        try:
            gv = float(geo)
        except (TypeError, ValueError):
            gv = math.nan
        if not (math.isfinite(gv) and gv >= 0):
            out.append(Problem(file, eid, "info.geodesic_distance", f"{geo!r} is not a finite distance >= 0"))
    if not out:
        try:
            Episode.from_habitat(d, where=where)
        except EpisodeFileError as e:
            out.append(Problem(file, eid, "entry", str(e).split(": ", 1)[-1]))
    return out


def file_problems(path, task: str | None) -> tuple[list[Episode], list[Problem]]:
    """Parse an episode file entry by entry: (the episodes that parse, every file-level problem). ``task``
    None infers it from the file (then only a file mixing both kinds is a task problem)."""
    file = str(path)
    try:
        items = read_episode_items(path)
    except EpisodeFileError as e:
        return [], [Problem(file, None, "file", str(e))]  # the message names the file
    eps, probs = [], []
    for i, d in enumerate(items):
        p = entry_problems(d, f"[{i}]", file)
        if p:
            probs += p
        else:
            eps.append(Episode.from_habitat(d, where=f"{file} [{i}]"))
    counts = Counter((e.scene_id, e.episode_id) for e in eps)  # habitat's ids are unique within a scene
    for (sid, eid), n in counts.items():
        if n > 1:
            probs.append(
                Problem(file, eid, "episode_id", f"appears {n} times in scene '{sid}'; ids must be unique per scene")
            )
    inst = [e.is_instance for e in eps]
    if task is None and eps and any(inst) and not all(inst):
        probs.append(
            Problem(
                file,
                None,
                "task",
                f"{inst.count(True)} of {len(eps)} episodes are Instance-ImageNav episodes "
                "(goals[0].object_id), the others ImageNav: a file holds one task",
            )
        )
    if eps and task == "instance_imagenav" and not all(inst):
        k = inst.count(False)
        probs.append(
            Problem(
                file,
                None,
                "task",
                f"{k} of {len(eps)} episodes have no goals[0].object_id, so this is not an "
                "Instance-ImageNav file; run it with --task imagenav",
            )
        )
    if eps and task == "imagenav" and any(inst):
        probs.append(
            Problem(
                file,
                None,
                "task",
                f"{inst.count(True)} of {len(eps)} episodes are Instance-ImageNav episodes "
                "(goals[0].object_id); run this file with --task instance_imagenav",
            )
        )
    return eps, probs


def scene_problems(
    episodes: list[Episode],
    file: str,
    load_scene,
    tol_m: float = 0.3,
    tol_rel: float = 0.1,
    position_tolerance_m: float = 0.3,
    floor_tolerance_m: float = 0.5,
    progress=None,
) -> list[Problem]:
    """Check each episode on its scene (``load_scene(scene_id) -> Scene``); see the module docstring."""
    out: list[Problem] = []
    by_scene: dict[str, list[Episode]] = {}
    for e in episodes:
        by_scene.setdefault(e.scene_id, []).append(e)
    for sid, eps in by_scene.items():
        try:
            scene = load_scene(sid)
            grid = scene.navgrid
        except ValueError as err:  # SceneLoadError and friends
            out += [Problem(file, e.episode_id, "scene_id", str(err)) for e in eps]
            if progress:
                progress(len(eps))
            continue
        for e in eps:
            out += _episode_on_scene(e, scene, grid, file, tol_m, tol_rel, position_tolerance_m, floor_tolerance_m)
            if progress:
                progress(1)
    return out


def _distance_to_navigable(grid, x: float, z: float) -> float:
    sx, sz = grid.snap(x, z)
    return math.hypot(sx - x, sz - z)


def _episode_on_scene(e: Episode, scene, grid, file, tol_m, tol_rel, pos_tol, floor_tol) -> list[Problem]:
    out, outside = _placement_problems(e, scene, grid, file, pos_tol, floor_tol)
    if outside:
        return out
    eid = e.episode_id
    sx, _sy, sz = e.start_position
    gx, _gy, gz = e.goal_position
    if e.is_instance:
        objs = {o.object_id: o for o in scene.objects}
        if int(e.goal_object_id) not in objs:
            out.append(
                Problem(
                    file,
                    eid,
                    "goals[0].object_id",
                    f"scene '{e.scene_id}' has no object {e.goal_object_id} ({len(objs)} objects)",
                )
            )
            return out
        if out:
            return out
        field = grid.geodesic_field_to_mask(object_footprint(grid, objs[int(e.goal_object_id)]))
        ssx, ssz = grid.snap(sx, sz)
        recomputed = grid.sample_field(field, ssx, ssz)
    else:
        if out:
            return out
        ssx, ssz = grid.snap(sx, sz)
        recomputed = grid.geodesic_distance(ssx, ssz, gx, gz)
    return _geodesic_problems(e, file, recomputed, tol_m, tol_rel)


def _placement_problems(e: Episode, scene, grid, file, pos_tol, floor_tol) -> tuple[list[Problem], bool]:
    """Where the start and the goal lie: on the floor's height, on navigable floor, inside the scene's
    bounds; and whether the goal lies outside them (nothing more can then be checked)."""
    out = []
    eid = e.episode_id
    lo, hi = scene.bounds
    sx, sy, sz = e.start_position
    if abs(sy - grid.floor_y) > floor_tol:
        out.append(
            Problem(
                file,
                eid,
                "start_position",
                f"y = {sy:.2f} is {sy - grid.floor_y:+.2f} m from the "
                f"scene's floor at {grid.floor_y:.2f}; check --up and --scale for this scene",
            )
        )
    d = _distance_to_navigable(grid, sx, sz)
    if d > pos_tol:
        out.append(
            Problem(
                file,
                eid,
                "start_position",
                f"({sx:.2f}, {sz:.2f}) is {d:.2f} m from navigable floor "
                f"(tolerance {pos_tol} m): inside an obstacle or off the floor",
            )
        )
    gx, _gy, gz = e.goal_position
    if not (lo[0] - pos_tol <= gx <= hi[0] + pos_tol and lo[2] - pos_tol <= gz <= hi[2] + pos_tol):
        out.append(
            Problem(
                file,
                eid,
                "goals[0].position",
                f"({gx:.2f}, {gz:.2f}) is outside the scene's bounds "
                f"x [{lo[0]:.2f}, {hi[0]:.2f}], z [{lo[2]:.2f}, {hi[2]:.2f}]",
            )
        )
        return out, True
    gd = _distance_to_navigable(grid, gx, gz)
    if gd > pos_tol:
        what = "goal camera" if e.is_instance else "goal"
        out.append(
            Problem(
                file,
                eid,
                "goals[0].position",
                f"the {what} ({gx:.2f}, {gz:.2f}) is {gd:.2f} m from "
                "navigable floor: inside an obstacle or off the floor (habitat's goals lie on its navmesh)",
            )
        )
    return out, False


def _geodesic_problems(e: Episode, file, recomputed: float, tol_m, tol_rel) -> list[Problem]:
    """The start-goal geodesic distance this scene gives (``recomputed``) against the file's."""
    out = []
    eid = e.episode_id
    if not math.isfinite(recomputed):
        out.append(Problem(file, eid, "goals[0].position", "the goal is unreachable from the start on this scene"))
    elif math.isfinite(e.geodesic_distance):
        tol = max(tol_m, tol_rel * recomputed)
        if abs(recomputed - e.geodesic_distance) > tol:
            out.append(
                Problem(
                    file,
                    eid,
                    "info.geodesic_distance",
                    f"the file says {e.geodesic_distance:.2f} m, "
                    f"the scene gives {recomputed:.2f} m (tolerance {tol:.2f} m): another scene version, "
                    "scale or up axis?",
                )
            )
    return out


def summarize_problems(problems: list[Problem], path) -> str:
    """One line: the first problem and how many more there are."""
    first = str(problems[0])
    if len(problems) == 1:
        return first
    return f"{first} (and {len(problems) - 1} more: 'ans-debit episodes validate {path}' lists them)"
