"""Episodes in lockstep (``ans-debit run --batch-episodes K``; the loop is ``runner.run_lockstep``): K
episodes step together in one process, and each step's observations go through the goal detector and the
learned mapper as one batch (``Batcher``).

Results are those of running the episodes one by one, bit for bit. Three things make that so:

- every episode keeps its own environment, agent, tracker and random generators (``runner.EpisodeRun``);
  only the networks' forward passes are shared, and an agent's step reads the same numbers whether they
  came from a batch or from its own call (``ANSAgent.act(obs, pre)``);
- the networks run on a batch only the parts whose kernels see many rows anyway (``Binocular.rpev_rows``:
  the encoder, the decoder and g; ``LearnedMapper.forward_rows``: the bev design's stem, first stage, lifting
  and head), and the rest row by row (a linear of one row a pair is a matrix-vector product, which rounds
  differently from a matrix product);
- whether a batch of B rows rounds as B single calls is up to the machine's kernels (oneDNN picks them by
  CPU and shape: on an AMD EPYC the mapper's deep 3 x 3 convolutions round differently for a batch, so
  they run row by row). So the first ``CHECKS`` batches of each size are computed both ways and compared
  (``ExactBatch``); a size that disagrees once runs row by row from then on, and while checking the
  results are the single calls' in either case.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

CHECKS = 3
"""Batches of a size computed both ways before that size runs batched."""


class ExactBatch:
    """``batch(inputs)`` -> per-input results equal to ``[single(x) for x in inputs]``, batched where the first
    ``checks`` batches of that size gave exactly the single calls' results (while checking, and for a size
    that disagreed once, the single calls' results). ``equal(a, b)`` compares two results."""

    def __init__(self, batch: Callable, single: Callable, equal: Callable, checks: int = CHECKS):
        self.batch_fn, self.single_fn, self.equal, self.checks = batch, single, equal, checks
        self.trusted: dict[int, bool] = {}
        """Batch size -> whether the batched path agreed with the single calls on its first ``checks``
        batches (absent while being checked)."""
        self._passed: dict[int, int] = {}

    def __call__(self, inputs: list) -> list:
        n = len(inputs)
        if n == 1:
            return [self.single_fn(inputs[0])]
        ok = self.trusted.get(n)
        if ok is None:
            singles = [self.single_fn(x) for x in inputs]
            batched = self.batch_fn(inputs)
            if len(batched) == n and all(self.equal(a, b) for a, b in zip(batched, singles)):
                self._passed[n] = self._passed.get(n, 0) + 1
                if self._passed[n] >= self.checks:
                    self.trusted[n] = True
            else:
                self.trusted[n] = False
            return singles
        return self.batch_fn(inputs) if ok else [self.single_fn(x) for x in inputs]


# ------------------------------------------------------------------------------------------ the networks
class _Done:
    """A finished future."""

    def __init__(self, value):
        self.value = value

    def result(self):
        return self.value


class _Row:
    """Row ``j`` of a batch's future result."""

    def __init__(self, fut, j: int):
        self.fut, self.j = fut, j

    def result(self):
        return self.fut.result()[self.j]


def _rpev_equal(a, b) -> bool:
    import torch

    return all(torch.equal(x, y) for x, y in zip(a[:4], b[:4])) and (
        (a.covis is None and b.covis is None) or torch.equal(a.covis, b.covis)
    )


class Batcher:
    """The shared networks of a lockstep group: before the group's step, ``prefetch(runs)`` computes what
    each agent's ``act`` would ask of the DEBiT detector and the learned mapper, as batches, and hands each
    agent its own results (``ANSAgent.prefetch``). Agents with other components compute theirs in ``act``."""

    def __init__(self):
        self._debit: dict[int, ExactBatch] = {}
        self._mapper: dict[tuple, ExactBatch] = {}
        self.seconds = {"perception": 0.0, "mapper": 0.0}
        self._pool = None

    def _debit_batch(self, model) -> ExactBatch:
        import torch

        from perception.model import stack_memories

        def single(item):
            img, mem = item
            with torch.no_grad():
                return model.rpev(img, mem), model.attention_map()

        def batch(items):
            with torch.no_grad():
                rows = model.rpev_rows(torch.cat([i for i, _ in items]), stack_memories([m for _, m in items]))
                att = model.attention_map()
            return [(r, None if att is None else att[j : j + 1]) for j, r in enumerate(rows)]

        key = id(model)
        if key not in self._debit:
            self._debit[key] = ExactBatch(batch, single, lambda a, b: _rpev_equal(a[0], b[0]))
        return self._debit[key]

    def _mapper_batch(self, model, level) -> ExactBatch:
        key = (id(model), level)
        if key not in self._mapper:
            self._mapper[key] = ExactBatch(
                lambda frames: model.predict(np.stack(frames), level, rows=True),
                lambda frame: model.predict(frame, level),
                lambda a, b: np.array_equal(a.obstacle, b.obstacle) and np.array_equal(a.explored, b.explored),
            )
        return self._mapper[key]

    def prefetch(self, runs: list) -> None:
        """Fill ``run.agent.prefetched`` for this step of every run (each run's ``step`` then uses it)."""
        import torch

        from perception.model import Binocular

        from ..agent.components import DebitPerception, LearnedMapper
        from ..agent.navigator import ANSAgent

        debit: dict[int, list] = {}
        mapper: dict[tuple, list] = {}
        for run in runs:
            agent = run.agent
            if not isinstance(agent, ANSAgent):
                continue
            obs = {k: run.obs[k] for k in agent.sensors}
            agent.begin_goal(obs)  # the goal image's memory, once per episode (as act does)
            agent.prefetched = {}
            p = agent.perception
            if isinstance(p, DebitPerception) and p.cache_goal:
                debit.setdefault(id(p.model), []).append((agent, obs))
            m = agent.mapper
            if isinstance(m, LearnedMapper) and agent.pitch_deg == 0.0:  # a tilted view is not mapped
                mapper.setdefault((id(m.model), m.obstacle_threshold), []).append((agent, obs))

        def detect(group) -> list:
            t0 = time.perf_counter()
            p0 = group[0][0].perception
            imgs = [Binocular.preprocess(torch.from_numpy(obs["rgb"][None])) for _, obs in group]
            outs = self._debit_batch(p0.model)([(img, a.perception.goal) for img, (a, _) in zip(imgs, group)])
            dt = (time.perf_counter() - t0) / len(group)
            self.seconds["perception"] += dt * len(group)
            return [agent.perception.result(r, att, dt) for (agent, _), (r, att) in zip(group, outs)]

        # as one agent's step does (AgentConfig.parallel_perception), the detector's batch runs in a second
        # thread while the mapper's batch and then the agents' own work (pose, map, planner) run here; each
        # agent waits for its row where its step reads the prediction. Both read only the observations.
        parallel = any(a._parallel for g in debit.values() for a, _ in g)
        if parallel and self._pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="batched-perception")
        for group in debit.values():
            fut = self._pool.submit(detect, group) if parallel else _Done(detect(group))
            for j, (agent, _) in enumerate(group):
                agent.prefetched["rpev"] = _Row(fut, j)
        for (_, level), group in mapper.items():
            t0 = time.perf_counter()
            m0 = group[0][0].mapper
            egos = self._mapper_batch(m0.model, level)([obs["rgb"] for _, obs in group])
            dt = (time.perf_counter() - t0) / len(group)
            for (agent, _), ego in zip(group, egos):
                agent.prefetched["ego"] = ego
                agent.mapper.seconds += dt
                agent.mapper.calls += 1
            self.seconds["mapper"] += dt * len(group)

    def trusted(self) -> dict:
        """Which batch sizes ran batched (True) or row by row (False), per network kind."""
        out = {}
        for kind, d in (("debit", self._debit), ("mapper", self._mapper)):
            sizes: dict[int, bool] = {}
            for eb in d.values():
                sizes.update(eb.trusted)
            out[kind] = {str(k): v for k, v in sorted(sizes.items())}
        return out
