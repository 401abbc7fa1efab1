"""Exact shared-prefix forking: one episode under several thresholds T, run once up to each step where
the switch's decision depends on T, then copied and continued separately (``ans-debit sweep``).

Why it is exact. Under the ``first`` switch rule every use of T in the navigator is a comparison of a
value with T (or with T times ``release_ratio`` / ``confirm_ratio``), made through ``ANSAgent._over``,
which lists each comparison it makes. A *branch* is one episode in progress (``runner.EpisodeRun``) with
a group of thresholds, run with the group's first. After each step every threshold of the group is put
through the step's comparisons. Thresholds that answer all of them as the branch's own did would have
taken the same path through the step (same inputs, same answers: same actions, same state), so they stay
in the branch; the others are split off by their answers, each class a new branch that starts from the
state before the step, with its own first threshold, and runs the step again (where it may split again).
That state is a copy the branch keeps every ``SNAPSHOT_EVERY`` steps, run on to the step before (a copy
costs about a tenth of a step of the learned pipeline; a few replayed steps per split cost less than a
copy at every step). A group of one threshold runs like an independent run, with no copies.

A copy is ``copy.deepcopy`` of the branch with the heavy, read-only objects shared (``shared_objects``:
models, thread pools, the scene, its navigation grid and renderer, gymnasium spaces, frozen dataclasses:
configs and episodes):
maps, planner, belief, pose filter, random generators and the simulator's state are copied.

Not exact, so a sweep runs such settings one threshold at a time (``fork_problem`` says why): the
``evidence`` rule (T scales the belief's updates, not only comparisons), and a rerun recording (each T's
recording is its own, from the first step).
"""

from __future__ import annotations

import concurrent.futures
import copy
import dataclasses
from dataclasses import dataclass, field, replace

from .agent import threshold_rhs
from .config import RunConfig

SHARED_TYPE_NAMES = ("Scene", "NavGrid", "Renderer")
"""Classes of the simulator that are read-only during an episode (shared by every branch)."""


def fork_problem(cfg: RunConfig, recording: bool = False) -> str | None:
    """Why runs of ``cfg`` that differ only in T cannot share a prefix exactly, or None when they can."""
    a = cfg.agent
    if a.kind != "ans":
        return f"agent.kind={a.kind} has no threshold"
    if a.switch.rule != "first":
        return f"agent.switch.rule={a.switch.rule} uses T beyond comparisons (it scales the belief's updates)"
    if recording:
        return "each threshold's rerun recording starts at the first step"
    return None


def _is_shared(o) -> bool:
    import torch

    if isinstance(o, (torch.nn.Module, concurrent.futures.Executor)):
        return True
    if dataclasses.is_dataclass(o) and not isinstance(o, type) and o.__dataclass_params__.frozen:
        if type(o).__name__.endswith(("Config", "Settings")) or type(o).__name__ == "Episode":
            return True  # configs and episodes: immutable, all the way down
    t = type(o)
    if t.__module__.startswith(("gymnasium.spaces", "open3d")):
        return True
    return t.__name__ in SHARED_TYPE_NAMES and t.__module__.startswith("ans_debit.sim")


def shared_objects(root, max_depth: int = 6) -> list:
    """The heavy read-only objects reachable from ``root`` through attributes, lists, tuples and dicts
    (``_is_shared``), which a fork shares instead of copying."""
    found, seen = [], set()

    def walk(o, depth):
        if id(o) in seen or depth > max_depth:
            return
        seen.add(id(o))
        if _is_shared(o):
            found.append(o)
            return
        if isinstance(o, dict):
            for v in o.values():
                walk(v, depth + 1)
        elif isinstance(o, (list, tuple)):
            for v in o:
                walk(v, depth + 1)
        else:
            d = getattr(o, "__dict__", None)
            if d is not None and type(o).__module__.split(".")[0] in ("ans_debit", "mapping", "perception", "planning"):
                for v in d.values():
                    walk(v, depth + 1)

    walk(root, 0)
    return found


def fork(run, shared: list):
    """A copy of the branch ``run`` that shares ``shared`` with it (``shared_objects``)."""
    memo = {id(o): o for o in shared}
    memo[id(shared)] = shared
    return copy.deepcopy(run, memo)


def with_threshold(cfg: RunConfig, t: float) -> RunConfig:
    return replace(cfg, agent=replace(cfg.agent, switch=replace(cfg.agent.switch, threshold=t)))


def split_by_answers(tests: list[tuple[float, str | None, bool]], switch, group: list[float]) -> list[list[float]]:
    """The thresholds of ``group`` in classes by their answers to the step's comparisons ``tests``
    (``ANSAgent.threshold_tests``), in the order of first appearance (the group's first threshold's class
    first)."""
    classes: dict[tuple, list[float]] = {}
    for t in group:
        sw = replace(switch, threshold=t)
        key = tuple((x > threshold_rhs(sw, f)) if strict else (x >= threshold_rhs(sw, f)) for x, f, strict in tests)
        classes.setdefault(key, []).append(t)
    return list(classes.values())


@dataclass
class ForkStats:
    """Steps of one forked episode: ``executed`` (steps run, re-runs after a split included), ``total``
    (the steps the independent runs would take, summed over the thresholds), ``forks`` (splits), ``replayed``
    (of the executed: steps run again from a snapshot to reach a split)."""

    executed: int = 0
    total: int = 0
    forks: int = 0
    replayed: int = 0
    lengths: dict = field(default_factory=dict)

    @property
    def shared_share(self) -> float:
        """The share of the independent runs' steps not run again: 1 - executed / total."""
        return 1.0 - self.executed / self.total if self.total else 0.0


SNAPSHOT_EVERY = 16
"""Steps between the copies a branch keeps (``run_forked``)."""


def run_forked(
    cfg: RunConfig, thresholds: list[float], index: int, ep, snapshot_every: int = SNAPSHOT_EVERY
) -> tuple[dict[float, dict], ForkStats]:
    """Episode ``index`` under every threshold of ``thresholds`` (``cfg``'s own T is ignored): the record
    of each (what ``runner.run_one`` gives with that T) and the step counts. ``cfg`` must fork exactly
    (``fork_problem``)."""
    from .runner import EpisodeRun

    problem = fork_problem(cfg)
    if problem is not None:
        raise ValueError(f"these runs cannot fork exactly: {problem}")
    group = list(dict.fromkeys(float(t) for t in thresholds))
    root = EpisodeRun(with_threshold(cfg, group[0]), index, ep)
    shared = shared_objects(root)
    stats = ForkStats()
    out: dict[float, dict] = {}
    stack = [(root, group)]
    while stack:
        run, group = stack.pop()
        snap = None  # a copy of this branch at most ``snapshot_every`` steps back
        while not run.done:
            if len(group) == 1:
                run.agent.threshold_tests = None
                run.step()
                stats.executed += 1
                continue
            if snap is None or run.steps - snap.steps >= snapshot_every:
                snap = fork(run, shared)
                snap.agent.threshold_tests = None
            run.agent.threshold_tests = tests = []
            run.step()
            stats.executed += 1
            classes = split_by_answers(tests, run.cfg.agent.switch, group)
            if len(classes) == 1:
                continue
            stats.forks += len(classes) - 1
            group = classes[0]  # the branch's own threshold answers as it did: it goes on
            before = fork(snap, shared)  # the state before this step: the snapshot, run on to here
            while before.steps < run.steps - 1:
                before.step()
                stats.executed += 1
                stats.replayed += 1
            for k, cls in enumerate(classes[1:]):
                b = before if k == len(classes) - 2 else fork(before, shared)
                b.cfg = with_threshold(b.cfg, cls[0])
                b.agent.config = b.cfg.agent
                stack.append((b, cls))
        run.agent.threshold_tests = None
        rec = run.record()
        for t in group:
            out[t] = rec
            stats.lengths[t] = run.steps
    stats.total = sum(stats.lengths.values())
    return out, stats
