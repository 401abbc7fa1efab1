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

A setting swept beside T (``ans-debit sweep --vary``, ``run_forked_grid``) forks where it is first read: the
section "sweeping a setting beside T" below.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import copy
import dataclasses
import functools
import sys
from dataclasses import dataclass, field, replace

from ..agent.navigator import threshold_rhs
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
        if _holds_tracked(o):
            return False  # the swept setting lives here: each branch copies it (``fork_with_value``)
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
    value_forks: int = 0
    """Branches split off because the swept setting (``run_forked_grid``'s ``key``) was read."""
    first_reads: list = field(default_factory=list)
    """The steps at which branches holding several values of the swept setting read it (0: while starting)."""
    never_read: int = 0
    """Branches that held several values of the swept setting to their end (it was never read)."""
    restarted: int = 0
    """Values run again from the episode's start because their setting could not be swapped in a copy."""

    def add(self, other: ForkStats) -> None:
        """Sum ``other``'s counts into these (``lengths`` are per episode and not summed)."""
        for k in ("executed", "total", "forks", "replayed", "value_forks", "never_read", "restarted"):
            setattr(self, k, getattr(self, k) + getattr(other, k))
        self.first_reads.extend(other.first_reads)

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
    recs, stats = run_forked_grid(cfg, thresholds, index, ep, snapshot_every=snapshot_every)
    stats.lengths = {t: n for (_, t), n in stats.lengths.items()}
    return {t: rec for (_, t), rec in recs.items()}, stats


# ------------------------------------------------------------------- sweeping a setting beside T
# A setting swept beside T (``ans-debit sweep --vary KEY=V1,V2``) forks where it is first read. Its section of
# the config is replaced by an instance of a subclass that counts every read of the key (``tracked_config``);
# while a branch holds several values, a step during which the key was read is where they part: the branch
# goes on with its first value and the others start again from the state before the step, each a copy with
# its own value swapped in (``fork_with_value``). A value that was never read cannot have changed anything, so
# the steps before the first read are every value's steps, bit for bit. Reads that only copy the section
# (``dataclasses.replace``, which builds another instance of the counting class) do not count; every other
# read does, the comparisons and hashes of the section included. A read while an episode starts (building
# the agent, the environment, a cache key) parts the values at once: each runs from the start on its own.


class _Reads:
    """The reads of the swept setting in this process (every thread), while ``on``."""

    n = 0
    on = False


_COPY_CODES = frozenset(
    f.__code__ for f in (getattr(dataclasses, "replace", None), getattr(dataclasses, "_replace", None)) if f
)


@functools.cache
def _tracked_class(cls: type, name: str) -> type:
    """A subclass of the frozen dataclass ``cls`` that counts the reads of its field ``name`` (same name and
    module, so its repr and the sharing rules see the same config)."""

    def __getattribute__(self, attr, _get=object.__getattribute__):
        if attr == name and _Reads.on and sys._getframe(1).f_code not in _COPY_CODES:
            _Reads.n += 1
        return _get(self, attr)

    return type(
        cls.__name__, (cls,), {"__getattribute__": __getattribute__, "__module__": cls.__module__, "_tracks": name}
    )


def _is_tracked(o) -> bool:
    return getattr(type(o), "_tracks", None) is not None


def _holds_tracked(o, depth: int = 0) -> bool:
    """Whether the frozen config ``o`` is or holds (in its sections) a counting section."""
    if _is_tracked(o):
        return True
    if depth > 4 or not dataclasses.is_dataclass(o) or isinstance(o, type):
        return False
    return any(_holds_tracked(v, depth + 1) for v in vars(o).values() if dataclasses.is_dataclass(v))


def tracked_config(cfg: RunConfig, key: str, value) -> RunConfig:
    """``cfg`` with ``key`` set to ``value`` in a section that counts the key's reads (``_Reads``)."""
    from ..base.configtools import get_value, with_value

    path, _, name = key.rpartition(".")
    owner = get_value(cfg, path) if path else cfg
    cls = _tracked_class(type(owner), name)
    new = cls(**{f.name: (value if f.name == name else getattr(owner, f.name)) for f in dataclasses.fields(owner)})
    return with_value(cfg, path, new) if path else new


@contextlib.contextmanager
def _counting(on: bool):
    was, _Reads.on = _Reads.on, on
    try:
        yield
    finally:
        _Reads.on = was


class CannotSwap(Exception):
    """The swept setting is held where a copy of a branch does not reach (an object shared between branches)."""


def _tracked_reachable(root, max_depth: int = 12) -> list:
    """The counting sections reachable from ``root`` through attributes, containers and dataclass fields,
    into shared objects too (arrays, tensors and modules' parameters excepted)."""
    import numpy as np
    import torch

    found, seen = [], set()

    def walk(o, depth):
        if id(o) in seen or depth > max_depth or isinstance(o, (np.ndarray, torch.Tensor, str, bytes, int, float)):
            return
        seen.add(id(o))
        if _is_tracked(o):
            found.append(o)
        if isinstance(o, dict):
            for v in list(o.values()):
                walk(v, depth + 1)
        elif isinstance(o, (list, tuple, set, frozenset)):
            for v in list(o):
                walk(v, depth + 1)
        else:
            d = getattr(o, "__dict__", None)
            if isinstance(d, dict) and not isinstance(o, type):
                for k, v in list(d.items()):
                    if k not in ("_parameters", "_buffers"):
                        walk(v, depth + 1)

    walk(root, 0)
    return found


def fork_with_value(run, shared: list, key: str, value):
    """A copy of the branch ``run`` with the swept setting ``key`` at ``value`` wherever the branch holds it;
    ``CannotSwap`` where some holder is shared with other branches (the copy would keep the old value)."""
    name = key.rpartition(".")[2]
    with _counting(False):
        memo = {id(o): o for o in shared}
        memo[id(shared)] = shared
        new = copy.deepcopy(run, memo)
        for o in list(memo.values()):
            if _is_tracked(o) and type(o)._tracks == name and not any(o is x for x in shared):
                object.__setattr__(o, name, value)
        for o in _tracked_reachable(new):
            v = object.__getattribute__(o, type(o)._tracks)
            if type(v) is not type(value) or v != value:
                raise CannotSwap(f"{key} is held by an object shared between branches")
    return new


def run_forked_grid(
    cfg: RunConfig,
    thresholds: list[float],
    index: int,
    ep,
    key: str | None = None,
    values: list | None = None,
    snapshot_every: int = SNAPSHOT_EVERY,
) -> tuple[dict[tuple[int, float], dict], ForkStats]:
    """Episode ``index`` under every threshold of ``thresholds`` and, with ``key``, every value of ``values``
    for that setting (``cfg``'s own T and value are ignored): the record of each (value index, T), what
    ``runner.run_one`` gives with those settings, and the step counts (``lengths`` by (value index, T)). The
    branches part where T decides (``split_by_answers``) and where the setting is read (the section above).
    ``cfg`` must fork exactly over T (``fork_problem``)."""
    problem = fork_problem(cfg)
    if problem is not None:
        raise ValueError(f"these runs cannot fork exactly: {problem}")
    grid = _Grid(cfg, index, ep, key, list(values) if key is not None else [None], snapshot_every)
    grid.seed(list(dict.fromkeys(float(t) for t in thresholds)))
    while grid.stack:
        grid.branch(*grid.stack.pop())
    grid.stats.total = sum(grid.stats.lengths.values())
    return grid.out, grid.stats


class _Grid:
    """``run_forked_grid``'s branches: a stack of (run, value indices, thresholds, shared objects), each
    run until it ends or parts (``branch``), its record given to every (value, T) it still stands for."""

    def __init__(self, cfg: RunConfig, index: int, ep, key: str | None, vals: list, snapshot_every: int):
        self.cfg, self.index, self.ep, self.key, self.vals = cfg, index, ep, key, vals
        self.snapshot_every = snapshot_every
        self.stats = ForkStats()
        self.out: dict[tuple[int, float], dict] = {}
        self.stack: list[tuple] = []

    def cfg_of(self, vi: int, t: float) -> RunConfig:
        c = with_threshold(self.cfg, t)
        return tracked_config(c, self.key, self.vals[vi]) if self.key is not None else c

    def start(self, vi: int, tg: list[float], first: bool = False):
        """A branch from the episode's start, and whether starting read the setting. Only the first has the
        process's cached environment (``runner._env_for``); the others, which run beside it, their own."""
        from .runner import EpisodeRun, new_env

        n0 = _Reads.n
        with _counting(self.key is not None):
            c = self.cfg_of(vi, tg[0])
            run = (
                EpisodeRun(c, self.index, self.ep)
                if first
                else EpisodeRun(c, self.index, self.ep, env=new_env(c, True))
            )
        return run, _Reads.n != n0

    def seed(self, group: list[float]) -> None:
        """The first branches: one for every value where starting reads the setting, else one for all."""
        root, read = self.start(0, group, first=True)
        if read and len(self.vals) > 1:  # the setting decides from the first step: every value on its own
            self.stats.value_forks += len(self.vals) - 1
            self.stats.first_reads.append(0)
            self.stack.append((root, [0], group, shared_objects(root)))
            for vi in range(1, len(self.vals)):
                b = self.start(vi, group)[0]
                self.stack.append((b, [vi], group, shared_objects(b)))
        else:
            self.stack.append((root, list(range(len(self.vals))), group, shared_objects(root)))

    def swapped(self, run, shared, vi: int, tg: list[float]):
        """A copy of ``run`` with value ``vi`` (or, where it cannot be swapped, that value from the start)."""
        try:
            return fork_with_value(run, shared, self.key, self.vals[vi]), shared
        except CannotSwap:
            self.stats.restarted += 1
            b = self.start(vi, tg)[0]
            return b, shared_objects(b)

    def part(self, src, vg: list[int], tg: list[float], shared, at: int | None) -> None:
        """The values ``vg[1:]`` go on as copies of ``src``, each with its own value swapped in; ``at``: the
        step the setting was first read (counted in the stats), None where only the record read it."""
        if at is not None:
            self.stats.value_forks += len(vg) - 1
            self.stats.first_reads.append(at)
        for vi in vg[1:]:
            b, sh = self.swapped(src, shared, vi, tg)
            self.stack.append((b, [vi], tg, sh))

    def branch(self, run, vg: list[int], tg: list[float], shared) -> None:
        """Run one branch to its end, parting off the thresholds and values that answer otherwise."""
        stats = self.stats
        tracking = len(vg) > 1
        snap = None  # a copy of this branch at most ``snapshot_every`` steps back
        last = _Reads.n
        with _counting(tracking):
            while not run.done:  # ``done`` may read the setting too: it counts toward the step that follows
                if len(tg) == 1 and not tracking:
                    run.agent.threshold_tests = None
                    run.step()
                    stats.executed += 1
                    continue
                if snap is None or run.steps - snap.steps >= self.snapshot_every:
                    with _counting(False):
                        snap = fork(run, shared)
                    snap.agent.threshold_tests = None
                run.agent.threshold_tests = tests = [] if len(tg) > 1 else None
                run.step()
                stats.executed += 1
                read = tracking and _Reads.n != last
                with _counting(False):  # the sweep's own look at the ratios is not the agent's
                    classes = split_by_answers(tests, run.cfg.agent.switch, tg) if len(tg) > 1 else [tg]
                last = _Reads.n
                if len(classes) == 1 and not read:
                    continue
                with _counting(False):
                    if self._split(run, snap, vg, tg, shared, classes, read):
                        vg, tracking = vg[:1], False
                tg = classes[0]  # the branch's own threshold answers as it did: it goes on
            run.agent.threshold_tests = None
            if tracking and _Reads.n != last:  # the last ``done`` read it: the others go on from here
                with _counting(False):
                    self.part(run, vg, tg, shared, run.steps)
                vg, tracking = vg[:1], False
            last = _Reads.n
            rec = run.record()
            if tracking and _Reads.n != last:  # never read while running, but the record reads it
                with _counting(False):
                    self.part(run, vg, tg, shared, None)  # done already: each copy only makes its record
                vg = vg[:1]
            elif tracking:
                stats.never_read += 1
        for vi in vg:
            for t in tg:
                self.out[(vi, t)] = rec
                stats.lengths[(vi, t)] = run.steps

    def _split(self, run, snap, vg: list[int], tg: list[float], shared, classes: list, read: bool) -> bool:
        """The step ``run`` just took parted its thresholds into ``classes`` (the first stays with it) or
        read the setting: the others go on from a copy of the state before that step (the snapshot, run on
        to there). True when the other values parted off (the branch then keeps only its own)."""
        stats = self.stats
        before = fork(snap, shared)
        while before.steps < run.steps - 1:
            before.step()
            stats.executed += 1
            stats.replayed += 1
        if read:  # the other values run this step again, each with its own value
            self.part(before, vg, tg, shared, run.steps)
            vg = vg[:1]
        stats.forks += len(classes) - 1
        for k, cls in enumerate(classes[1:]):
            b = before if k == len(classes) - 2 else fork(before, shared)
            b.cfg = with_threshold(b.cfg, cls[0])
            b.agent.config = b.cfg.agent
            self.stack.append((b, vg, cls, shared))
        return read
