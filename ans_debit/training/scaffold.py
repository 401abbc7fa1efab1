"""What every trainer's run shares (the encoder's ``train croco|rpev``, ``train mapper``, ``train pose``), so that
each trainer holds only its data, model, loss and step:

- ``TrainingRun``: the run directory. ``--out`` must be new unless ``--resume``; ``config.json`` (the train and
  data configs) is written once and a resume under other settings is refused, naming the first difference;
  ``init.json`` records the checkpoint a run started from as it was then; ``commands.txt`` gets every command
  line that started or resumed the run; one writer at a time (the lock). ``restore`` reads the train state
  back (model, optimiser, step, seconds trained) and drops the log rows after it, which the resumed run writes
  again.
- ``run_steps``: the loop. The chunks of a ``ChunkStream`` (rendered by worker processes ahead of the model)
  mixed over the last ``mix_chunks``, exactly as an uninterrupted run mixes them wherever a run was resumed;
  the trainer's ``step_fn`` on each; ``log.csv`` every 10 steps (the step's figures, the rate, the share of
  time spent waiting for data), ``eval.csv`` every ``eval_every`` steps, the train state every ``ckpt_every``
  steps, snapshots every ``snapshot_every``; a progress bar; on Ctrl-C, SIGTERM or a lost rendering worker
  the train state saved before the error goes on (a one-line error for the worker).
- ``append_csv``, ``truncate_csv``, ``hardware``: the logs and the card's hardware record.

Only rank 0 of a multi-process run (``torchrun``) writes files.
"""

from __future__ import annotations

import csv
import json
import os
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

from ..base.errors import Terminated, UserError, WorkerError, raise_if_stop_requested, uninterrupted


def append_csv(path: Path, row: dict) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow({k: ("" if v is None else v) for k, v in row.items()})
        f.flush()


def truncate_csv(path: Path, step: int) -> None:
    """Drop the rows after ``step`` (a resumed run writes them again)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    keep = [r for r in rows if int(r["step"]) <= step]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(keep)


def hardware(device: str = "cpu") -> dict:
    """What a run ran on: CPU model, cores, torch version, and the GPU where there is one."""
    import platform

    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    doc = {"cpu": cpu, "cores": os.cpu_count(), "torch": torch.__version__, "device": device}
    if device.startswith("cuda") and torch.cuda.is_available():
        doc["gpu"] = torch.cuda.get_device_name(0)
    return doc


def lost_renderer(e: WorkerError, step: int, out: Path) -> WorkerError:
    """The one-line error of a training run that lost a rendering worker: the state is saved, go on."""
    return WorkerError(f"{e}; the train state at step {step} is saved in '{out}': continue with --resume")


class ChunkStream:
    """Chunks in order, rendered ``prefetch`` ahead by ``workers`` processes: chunk c is
    ``job((task, seed, c, asdict(data)))`` (each trainer gives its own ``job``)."""

    def __init__(self, task: str, seed: int, data, job, first_chunk: int = 0):
        from ..base.workers import OrderedPool, worker_signals

        self.task, self.seed, self.data = task, seed, data
        self.job = job
        self.next_chunk = first_chunk
        self.pool = (
            OrderedPool(data.workers, initializer=worker_signals, describe=lambda a: f"training chunk {a[2]}")
            if data.workers > 0
            else None
        )
        self.ready: deque = deque()
        self.waited_s = 0.0
        for _ in range(data.prefetch):
            self._submit()

    def _submit(self):
        args = (self.task, self.seed, self.next_chunk, asdict(self.data))
        if self.pool:
            self.pool.submit(self.job, args)
        else:
            self.ready.append(self.job(args))
        self.next_chunk += 1

    def get(self) -> dict:
        t = time.perf_counter()
        out = self.pool.get() if self.pool else self.ready.popleft()
        self.waited_s += time.perf_counter() - t
        self._submit()
        return out

    def close(self):
        if self.pool is not None:
            self.pool.close()


class TrainingRun:
    """A training run's directory (module docstring), as a context manager that holds its lock. ``doc`` is the
    config record; ``difference(old, now)`` the first difference of two such records that a resume refuses
    (None: none); ``init`` the record of the checkpoint the run starts from (written when it begins)."""

    def __init__(
        self,
        out: Path,
        doc: dict,
        resume: bool,
        command: str | None,
        difference: Callable,
        init: dict | Callable[[], dict] | None = None,
        rank: int = 0,
    ):
        self.out, self.doc, self.resume, self.command = Path(out), doc, resume, command
        self.difference, self.init, self.rank = difference, init, rank
        self.cfg_path, self.state_path = self.out / "config.json", self.out / "state.safetensors"
        self.seconds_before = 0.0
        self.lock = None

    def __enter__(self) -> TrainingRun:
        from ..base.rundir import RunLock, atomic_write_text, dumps

        out = self.out
        if self.rank == 0:
            if out.exists() and any(p.name != ".lock" for p in out.iterdir()) and not self.resume:
                raise UserError(f"training directory '{out}' already exists; pass --resume or choose another --out")
            out.mkdir(parents=True, exist_ok=True)
            self.lock = RunLock(out)
            self.lock.__enter__()
        try:
            if self.cfg_path.exists():
                d = self.difference(json.loads(self.cfg_path.read_text()), json.loads(dumps(self.doc)))
                if d is not None:
                    raise UserError(
                        f"--resume: '{self.cfg_path}' was made with other settings: {d[0]} is {json.dumps(d[1])} "
                        f"there, {json.dumps(d[2])} now"
                    )
            elif self.rank == 0:
                atomic_write_text(self.cfg_path, dumps(self.doc, indent=2) + "\n")
                if self.init is not None:
                    # what the run started from, as it was then: the file at that path may be replaced later
                    # (a shipped checkpoint overwritten by this run's own export), its card with it
                    init = self.init() if callable(self.init) else self.init
                    atomic_write_text(out / "init.json", dumps(init, indent=2) + "\n")
            if self.rank == 0 and self.command:
                with open(out / "commands.txt", "a") as fh:
                    fh.write(self.command + "\n")
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def __exit__(self, *exc) -> None:
        if self.lock is not None:
            self.lock.__exit__(None, None, None)
            self.lock = None

    def restore(self, model, opt, seconds_fallback: Callable[[Path], float] | None = None) -> int:
        """The step the run is at (0 for a new one), the model and optimiser restored from the train state on
        ``--resume``; ``seconds_before`` the seconds trained so far (a state from before the trainers recorded
        them: ``seconds_fallback(log.csv)`` where given, else 0)."""
        from perception.train import load_state

        if not (self.resume and self.state_path.exists()):
            return 0
        meta = load_state(self.state_path, model, opt)
        step = int(meta["step"])
        if seconds_fallback is None:
            self.seconds_before = float(meta.get("train_seconds", 0.0))
        else:
            self.seconds_before = float(meta.get("train_seconds", -1.0))
            if self.seconds_before < 0:
                self.seconds_before = seconds_fallback(self.out / "log.csv") if self.rank == 0 else 0.0
        if self.rank == 0:
            truncate_csv(self.out / "log.csv", step)
            truncate_csv(self.out / "eval.csv", step)
        return step


class _Mix:
    """The chunk step k trains on: the merge of the ``mix_chunks`` most recent chunks up to chunk
    k // ``steps_per_chunk``, the same wherever a run was resumed."""

    def __init__(self, stream, data, merge: Callable, first: int):
        self.stream, self.data, self.merge = stream, data, merge
        self.recent: deque = deque(maxlen=data.mix_chunks)
        self.loaded, self.chunk, self.chunk_id = first - 1, None, None

    def at(self, step: int):
        if self.chunk_id != step // self.data.steps_per_chunk:
            self.chunk_id = step // self.data.steps_per_chunk
            while self.loaded < self.chunk_id:
                self.recent.append(self.stream.get())
                self.loaded += 1
            self.chunk = self.merge(self.recent)
        return self.chunk


class _Rate:
    """A log row's throughput since the last row: ``<name>_per_s`` and the share of the time spent waiting
    for data."""

    def __init__(self, stream, name: str):
        self.stream, self.name = stream, name
        self.t_last, self.seen_since, self.wait_before = time.perf_counter(), 0, 0.0

    def row(self, step: int, figures: dict) -> dict:
        now = time.perf_counter()
        waited = self.stream.waited_s - self.wait_before
        row = {
            "step": step,
            **figures,
            f"{self.name}_per_s": round(self.seen_since / (now - self.t_last), 2),
            "wait_fraction": round(waited / (now - self.t_last), 4),
        }
        self.t_last, self.seen_since, self.wait_before = now, 0, self.stream.waited_s
        return row


def run_steps(
    run: TrainingRun,
    cfg,
    data,
    task: str,
    job,
    step_fn: Callable[[dict, int], tuple[dict, float]],
    evaluate: Callable[[], dict],
    model,
    opt,
    step: int,
    *,
    merge: Callable,
    rate_name: str,
    per_step: int,
    desc: str,
    bar_disable: bool | None = False,
    snapshot: Callable[[int, dict], None] | None = None,
) -> tuple[int, dict, Callable[[], dict]]:
    """Train from ``step`` to ``cfg.steps`` (module docstring): ``step_fn(chunk, step) -> (figures, loss)`` does
    one step (the figures go into its log row as they are, ahead of the rate and the waiting share); ``merge``
    makes one chunk of the mixed ones; ``evaluate()`` gives the held-out figures; ``per_step`` is what a step
    consumes, logged as ``<rate_name>_per_s``; ``snapshot(step, extra)`` writes a snapshot every
    ``cfg.snapshot_every`` steps (where the config has one); ``bar_disable`` is tqdm's ``disable`` (None: off where
    stderr is no terminal; always off on ranks other than 0). Returns the step reached, the last evaluation
    and the function that gives the card's ``train_seconds`` record."""
    from tqdm import tqdm

    from perception.train import save_state

    out, rank = run.out, run.rank
    first = max(0, step // data.steps_per_chunk - data.mix_chunks + 1)
    stream = ChunkStream(task, cfg.seed, data, job, first_chunk=first)
    mix = _Mix(stream, data, merge, first)
    bar = tqdm(total=cfg.steps, initial=step, desc=desc, unit="step", disable=bar_disable if rank == 0 else True)
    rate = _Rate(stream, rate_name)
    t_start = rate.t_last

    def extra() -> dict:
        return {"train_seconds": round(run.seconds_before + time.perf_counter() - t_start, 2)}

    def save() -> None:
        if rank == 0:
            save_state(run.state_path, model, opt, step, extra())

    every = getattr(cfg, "snapshot_every", 0)
    result: dict = {}
    try:
        while step < cfg.steps:
            chunk = mix.at(step)
            with uninterrupted(raise_at_exit=False):  # a signal waits for the step: no half-made update is saved
                figures, loss = step_fn(chunk, step)
                step += 1
            rate.seen_since += per_step
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.4f}")
            if rank == 0 and (step % 10 == 0 or step == cfg.steps):
                append_csv(out / "log.csv", rate.row(step, figures))
            if rank == 0 and (step % cfg.eval_every == 0 or step == cfg.steps):
                result = {"step": step, **evaluate()}
                append_csv(out / "eval.csv", result)
            if step % cfg.ckpt_every == 0 or step == cfg.steps:
                save()
            if rank == 0 and snapshot is not None and every and step % every == 0:
                snapshot(step, extra())
            raise_if_stop_requested()
    except (KeyboardInterrupt, Terminated):
        save()
        raise
    except WorkerError as e:
        save()
        raise lost_renderer(e, step, out) from None
    finally:
        stream.close()
        bar.close()
    return step, result, extra
