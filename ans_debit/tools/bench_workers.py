"""``ans-debit bench workers``: how worker processes start (``ans_debit.base.workers``) per start method, each
timed in a fresh process that ran a parallel torch op first, and whether their episodes equal one
process's."""

from __future__ import annotations

import json
import os
import time

from .bench import machine_info


def _ready(_) -> int:
    return os.getpid()


def _workers_child(spec: dict) -> dict:
    """``bench workers`` in a fresh process, for one start method: run a parallel torch op here first (as
    loading a checkpoint does), then time the workers' start (cold: the first pool of the process, warm: the
    next) and a short run's episodes on them."""
    import torch

    from ..base.configtools import from_dict, to_dict
    from ..base.errors import WorkerError
    from ..base.workers import OrderedPool
    from ..runs.config import RunConfig
    from ..runs.runner import _worker_init, _worker_run, describe_job

    torch.set_num_threads(os.cpu_count() or 1)
    float(torch.randn(1 << 22).to(torch.float64).sum())  # the parallel op that poisons a forked child
    cfg = from_dict(RunConfig, spec["config"])
    n, method = spec["workers"], spec["method"]
    out: dict = {}
    for label in ("cold", "warm"):
        t = time.perf_counter()
        pool = OrderedPool(
            n, _worker_init, (to_dict(cfg),), threads=spec["threads"], describe=describe_job, start_method=method
        )
        try:
            for _ in range(n):
                pool.submit(_ready, None)
            pids = [pool.get() for _ in range(n)]
            out[f"start_{label}_s"] = round(time.perf_counter() - t, 3)
            if label == "cold":
                out["distinct_workers"] = len(set(pids))
                t = time.perf_counter()
                try:
                    out["records"] = list(pool.imap(_worker_run, spec["jobs"]))
                    out["episodes_s"] = round(time.perf_counter() - t, 2)
                    out["hung"] = False
                except WorkerError as e:
                    out.update(hung=True, error=str(e), gave_up_after_s=round(time.perf_counter() - t, 1))
                    break
        finally:
            pool.close()
    return out


def bench_workers(
    workers: int = 2,
    methods: tuple[str, ...] = ("forkserver", "spawn", "fork"),
    episodes: int = 2,
    max_steps: int = 40,
    mapper: str = "depth",
    pose: str = "corrected",
    perception: str = "oracle",
    stall_s: float = 30.0,
    threads: int = 2,
) -> dict:
    """How worker processes start (``ans_debit.base.workers``), per start method, each in a fresh process that ran
    a parallel torch op first: seconds until ``workers`` workers answer (cold: the process's first pool,
    including a fork server's own start; warm: the next pool), the episodes' wall time on them, whether they
    hung (the watchdog's limit ``stall_s``) and whether their records equal one process's. Each worker runs
    torch on ``threads`` threads (the agent's own thread settings left at torch's default, 0), as it would on
    a machine with ``threads`` times the cores of the workers: a forked worker then hangs."""
    import subprocess
    import sys

    import torch

    from ..base.configtools import to_dict, with_value
    from ..runs.config import RunConfig
    from ..runs.runner import resolve, run_one

    cfg = RunConfig()
    for k, v in (
        ("episodes.num_episodes", episodes),
        ("env.max_steps", max_steps),
        ("agent.mapper", mapper),
        ("agent.pose", pose),
        ("agent.perception", perception),
        ("agent.learned.threads", 0),
        ("agent.correction.threads", 0),
        ("agent.debit.threads", 0),
    ):
        cfg = with_value(cfg, k, v)
    cfg, eps = resolve(cfg)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        reference = [run_one(cfg, i, e) for i, e in enumerate(eps)]
    finally:
        torch.set_num_threads(before)
    jobs = [(i, e.to_habitat()) for i, e in enumerate(eps)]
    out: dict = {
        "workers": workers,
        "threads_per_worker": threads,
        "episodes": episodes,
        "max_steps": max_steps,
        "components": [mapper, pose, perception],
    }
    for m in methods:
        spec = json.dumps({"method": m, "workers": workers, "threads": threads, "config": to_dict(cfg), "jobs": jobs})
        code = (
            "import json, sys; from ans_debit.tools.bench_workers import _workers_child; "
            "print(json.dumps(_workers_child(json.loads(sys.stdin.read()))))"
        )
        env = {**os.environ, "ANS_DEBIT_WORKER_STALL_S": str(stall_s)}
        t = time.perf_counter()
        p = subprocess.run(
            [sys.executable, "-c", code], input=spec, capture_output=True, text=True, env=env, timeout=900
        )
        if p.returncode != 0:
            last = (p.stderr.strip().splitlines() or ["?"])[-1]
            out[m] = {"failed": f"exit {p.returncode}: {last}"}
            continue
        res = json.loads(p.stdout.strip().splitlines()[-1])
        recs = res.pop("records", None)
        res["identical_records"] = None if recs is None else json.dumps(recs) == json.dumps(reference)
        res["process_s"] = round(time.perf_counter() - t, 2)
        out[m] = res
    out["machine"] = machine_info()
    return out
