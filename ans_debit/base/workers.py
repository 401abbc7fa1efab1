"""Worker processes that return results in submission order, start safely after torch has run, and are
watched: a worker that dies or stops making progress ends the wait with an error naming its job.

**Start method.** Workers are forked from a *fork server* (``multiprocessing``'s ``forkserver``), a clean
process started once per parent (fork + exec of a fresh Python) that imports the heavy libraries
(``PRELOAD``) and never runs a torch operation. Forking the parent itself is not safe: GNU OpenMP's thread
pool does not survive ``fork``, so once the parent has run one parallel torch op (loading a checkpoint with
``Tensor.to``, a training step), a forked child hangs in its first parallel op (a futex in libgomp; the
hang of ``run --workers 2 --mapper depth`` with the corrected pose). ``spawn`` is safe too but imports torch,
open3d and the project in every worker (seconds each); a fork from the fork server costs milliseconds
(``docs/sweeps.md``, "Worker processes", has the measurements). Since a fork-server child inherits nothing
from the parent at run time, each worker takes the parent's environment variables (``os.environ`` as it is
when the pool starts) and sets torch's thread count itself (``threads``: default the cores shared among the
workers), before the pool's initializer runs.

**Order.** ``multiprocessing.Pool`` shares one lock among its workers for reading jobs; an idle worker holds
it while it waits, so a worker killed by a signal (``kill -TERM -PGID``, a service manager stopping the
process group, the OOM killer) leaves the lock held and ``Pool.terminate()`` blocks forever. Here each
worker has a pipe of its own and shares no lock: job k goes to worker k mod n, every worker answers in
order, so the parent reads result k from worker k mod n.

**Watchdog.** While the parent waits for a result it polls the worker's pipe every ``POLL_S`` and looks at
the worker: a dead worker (end of file on its pipe, or no longer alive) killed by SIGINT or SIGTERM is
reported as that interruption (``Terminated``), so the parent saves and exits as if it had received the
signal itself; dead otherwise, it is a ``WorkerDied``. A worker that has made no progress for
``stall_limit_s()`` seconds (default ``DEFAULT_STALL_S``, environment variable ``ANS_DEBIT_WORKER_STALL_S``)
is killed and reported as ``WorkerHung``: deadlocked, stopped (SIGSTOP) or waiting on something that never
comes. Progress is the worker's CPU time (``/proc/PID/stat`` on Linux: a worker at work always uses CPU, a
hung one none) or its heartbeat counter (``beat()``, which the episode loop calls every step; the only
measure where there is no ``/proc``, and then only for jobs that beat). Both errors name the job
(``describe``), so the caller can say which episode or chunk was lost and how to continue. ``close()``
kills the workers (their jobs are pure: nothing is lost).
"""

from __future__ import annotations

import os
import signal
import threading
import time
import traceback
import weakref
from collections import deque
from collections.abc import Callable, Iterable, Iterator

from .errors import Terminated, UserError, WorkerError, begin_stop

START_METHOD = "forkserver"
"""How workers start (module docstring): ``forkserver``; ``fork`` hangs after a parallel torch op."""

PRELOAD = (
    "numpy",
    "torch",
    "open3d",
    "cv2",
    "skfmm",
    "ans_debit.runs.runner",
    "ans_debit.agent.navigator",
    "ans_debit.runs.sweep",
    "ans_debit.training.encoder",
    "ans_debit.training.mapper",
    "ans_debit.training.pose",
    "ans_debit.training.pairs",
)
"""Modules the fork server imports once, so that a worker starts in milliseconds. Importing them runs no
torch operation (nothing happens at import in this project), so the server never starts an OpenMP pool."""

STALL_ENV = "ANS_DEBIT_WORKER_STALL_S"
DEFAULT_STALL_S = 120.0
"""Seconds without progress (CPU time or heartbeat) after which a worker counts as hung."""
START_TIMEOUT_S = 120.0
"""Seconds the start of the workers may take (the fork server's first start imports ``PRELOAD``)."""
POLL_S = 0.5
"""How often the parent looks at the worker it waits for."""


class WorkerDied(WorkerError):
    """A worker process ended without answering."""


class WorkerHung(WorkerError):
    """A worker process made no progress for the stall limit; it was killed."""


def stall_limit_s() -> float:
    """The watchdog's limit: ``ANS_DEBIT_WORKER_STALL_S`` if set (seconds > 0), else ``DEFAULT_STALL_S``."""
    raw = os.environ.get(STALL_ENV)
    if raw is None or raw.strip() == "":
        return DEFAULT_STALL_S
    try:
        v = float(raw)
    except ValueError:
        v = float("nan")
    if not v > 0 or v == float("inf"):
        raise UserError(f"{STALL_ENV}={raw!r} is not a number of seconds above 0; unset it or set it to e.g. 300")
    return v


# --------------------------------------------------------------------------------- in the worker
_BEATS = None
_SLOT = 0


def beat() -> None:
    """Count one unit of progress of this worker's job (a no-op outside a worker): the watchdog's measure
    where the CPU time cannot be read. Cheap enough to call every step."""
    if _BEATS is not None:
        _BEATS[_SLOT] += 1


def default_threads(workers: int) -> int:
    """torch threads per worker: the cores shared among ``workers`` (at least one)."""
    return max(1, (os.cpu_count() or 1) // max(1, workers))


def _loop(conn, slot, beats, env, threads, initializer, initargs) -> None:
    global _BEATS, _SLOT
    os.environ.clear()
    os.environ.update(env)  # the parent's, as if forked from it
    _BEATS, _SLOT = beats, slot
    if threads:
        import torch

        torch.set_num_threads(threads)
    if initializer is not None:
        initializer(*initargs)
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        fn, arg = msg
        try:
            reply = ("ok", fn(arg))
        except BaseException as e:  # noqa: BLE001 - re-raised in the parent
            if not isinstance(e, (UserError, Terminated)):  # the parent's traceback ends at get(): say where
                frames = "".join(traceback.format_tb(e.__traceback__)[-4:]).rstrip()
                e.add_note("raised in the worker process at:\n" + frames)
            reply = ("err", e)
        try:
            conn.send(reply)
        except Exception as e:  # an unpicklable result or exception
            conn.send(("err", RuntimeError(f"a worker's answer could not be sent back: {e!r}")))


# --------------------------------------------------------------------------------- in the parent
def process_state(pid: int) -> tuple[int, str] | None:
    """(CPU ticks used so far, state letter) of process ``pid`` from ``/proc/PID/stat``; None where there
    is no such file (not Linux, or the process is gone)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            raw = fh.read().decode("ascii", "replace")
    except OSError:
        return None
    fields = raw[raw.rindex(")") + 2 :].split()  # after "pid (comm) ": state, ppid, ..., utime, stime
    return int(fields[11]) + int(fields[12]), fields[0]


_STATES = {
    "T": "stopped by a signal",
    "t": "stopped by a debugger",
    "D": "in an uninterruptible wait",
    "S": "waiting",
    "Z": "a zombie",
    "R": "running",
}


def _context(method: str):
    import multiprocessing as mp

    ctx = mp.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(list(PRELOAD))
    return ctx


def _start_all(procs, timeout_s: float, method: str) -> None:
    """Start ``procs`` within ``timeout_s`` (a fork server that never answers must not hang the parent). The
    starts run in a helper thread, except with ``fork``, which forks the calling thread as the old code did
    (GNU OpenMP's pool belongs to the thread that ran it: a fork from another thread would hide the hang)."""
    if method == "fork":
        for p in procs:
            p.start()
        return
    errors: list[BaseException] = []

    def start():
        try:
            for p in procs:
                p.start()
        except BaseException as e:  # noqa: BLE001 - re-raised below
            errors.append(e)

    t = threading.Thread(target=start, daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        raise WorkerError(
            f"the worker processes did not start within {timeout_s:.0f} s; run with --workers 1, or check "
            f"that python can start ('{method}' start method)"
        )
    if errors:
        raise WorkerError(f"the worker processes could not be started: {errors[0]!r}")


def _kill_all(procs) -> None:
    for p in procs:
        if p.pid is not None and p.exitcode is None:
            try:
                p.kill()
            except (OSError, ValueError):
                pass


class OrderedPool:
    """``workers`` processes (module docstring); ``submit`` jobs, ``get`` their results in submission order.
    ``threads``: torch threads per worker (None: ``default_threads``, 0: leave torch's default).
    ``describe(arg)`` names a job in the watchdog's errors (default: its position). ``start_method``: only
    for measuring the alternatives (``bench workers``); ``fork`` is unsafe once torch has run here."""

    def __init__(
        self,
        workers: int,
        initializer: Callable | None = None,
        initargs: tuple = (),
        threads: int | None = None,
        describe: Callable[[object], str] | None = None,
        start_method: str = START_METHOD,
    ):
        if workers < 1:
            raise ValueError(f"workers must be at least 1, not {workers}")
        self.stall_s = stall_limit_s()
        ctx = _context(start_method)
        self.start_method = start_method
        threads = default_threads(workers) if threads is None else threads
        self._describe = describe
        self._pending: deque[tuple[int, object, int]] = deque()  # (worker, job's arg, job number)
        self._next = 0
        self._beats = ctx.RawArray("Q", workers)
        env = dict(os.environ)
        self._procs, self._conns, children = [], [], []
        for slot in range(workers):
            parent, child = ctx.Pipe()
            args = (child, slot, self._beats, env, threads, initializer, initargs)
            self._procs.append(ctx.Process(target=_loop, args=args, daemon=True))
            self._conns.append(parent)
            children.append(child)
        # a pool left unclosed (an error before its owner's cleanup) must not hold the interpreter's exit:
        # multiprocessing joins its children there, and a stopped one never ends on the SIGTERM it is sent
        self._finalizer = weakref.finalize(self, _kill_all, self._procs)
        try:
            _start_all(self._procs, START_TIMEOUT_S, start_method)
        except BaseException:
            self.close()
            raise
        finally:
            for c in children:
                c.close()

    @property
    def pending(self) -> int:
        return len(self._pending)

    def pids(self) -> list[int | None]:
        return [p.pid for p in self._procs]

    def submit(self, fn: Callable, arg) -> None:
        w = self._next % len(self._procs)
        try:
            self._conns[w].send((fn, arg))
        except (BrokenPipeError, OSError):
            pass  # a dead worker: its get() reports it, in order
        self._pending.append((w, arg, self._next))
        self._next += 1

    def get(self):
        """The result of the oldest pending job (its exception, re-raised); ``WorkerDied``, ``WorkerHung``
        or ``Terminated`` if its worker went away or stopped making progress."""
        w, arg, number = self._pending.popleft()
        conn, proc = self._conns[w], self._procs[w]
        token, since = self._progress(w), time.monotonic()
        try:
            while not conn.poll(POLL_S):
                if not proc.is_alive():
                    self._died(w, arg, number)
                now, t = time.monotonic(), self._progress(w)
                if t != token:
                    token, since = t, now
                elif now - since > self.stall_s and self._judged(t):
                    self._hung(w, arg, number, now - since)
            status, value = conn.recv()
        except (EOFError, OSError):
            self._died(w, arg, number)
        if status == "err":
            if not isinstance(value, (UserError, Terminated)):
                value.add_note(f"(in {self._what(w, arg, number)})")
            raise value
        return value

    def _progress(self, w: int):
        st = process_state(self._procs[w].pid)
        return (None if st is None else st[0], int(self._beats[w]))

    @staticmethod
    def _judged(token) -> bool:
        """Whether no progress can be seen: always where the CPU time is read; else only once the job has
        beaten (a job that never calls ``beat()`` cannot be judged without ``/proc``)."""
        return token[0] is not None or token[1] > 0

    def _what(self, w: int, arg, number: int) -> str:
        job = self._describe(arg) if self._describe is not None else f"job {number}"
        return f"the worker process (pid {self._procs[w].pid}) running {job}"

    def _died(self, w: int, arg, number: int):
        p = self._procs[w]
        p.join(timeout=5)
        code = p.exitcode
        if code is not None and -code in (signal.SIGINT, signal.SIGTERM):
            begin_stop()
            raise Terminated(-code)
        how = f"was killed by signal {-code}" if code is not None and code < 0 else f"exited with code {code}"
        raise WorkerDied(f"{self._what(w, arg, number)} {how} without answering")

    def _hung(self, w: int, arg, number: int, idle_s: float):
        st = process_state(self._procs[w].pid)
        state = f" ({_STATES.get(st[1], 'state ' + st[1])})" if st is not None else ""
        what = self._what(w, arg, number)
        self._procs[w].kill()
        raise WorkerHung(
            f"{what} made no progress for {idle_s:.0f} s{state} and was stopped (the limit is "
            f"{STALL_ENV}={self.stall_s:g} s)"
        )

    def imap(self, fn: Callable, items: Iterable, ahead: int = 2) -> Iterator:
        """``fn(item)`` for every item, in order, with up to ``ahead`` jobs per worker in flight."""
        it = iter(items)
        limit = max(1, ahead) * len(self._procs)
        for item in it:
            self.submit(fn, item)
            if self.pending >= limit:
                yield self.get()
        while self.pending:
            yield self.get()

    def close(self) -> None:
        for c in self._conns:
            try:
                c.send(None)
            except (BrokenPipeError, OSError, ValueError):
                pass
        for p in self._procs:
            if p.pid is not None and p.is_alive():
                p.kill()
        for p, c in zip(self._procs, self._conns):
            if p.pid is not None:
                p.join(timeout=10)
            c.close()
        self._pending.clear()

    def __enter__(self) -> OrderedPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ------------------------------------------------------------------------------------------- Ray
RAY_INSTALL = "pip install 'ans-debit[ray]' (or: pip install ray)"


def import_ray():
    """Ray, or a one-line error that says how to install it (``--ray-address``)."""
    from .errors import UserError

    try:
        import ray
    except ImportError:
        raise UserError(
            f"--ray-address needs Ray, which is not installed here; install it with {RAY_INSTALL}"
        ) from None
    return ray


_RAY_INIT_KEY = None


def _ray_call(init, fn, arg):
    """A Ray task: run the pool's initializer once per worker process (per pool), then ``fn(arg)``."""
    global _RAY_INIT_KEY
    key, initializer, initargs = init
    if _RAY_INIT_KEY != key and initializer is not None:
        initializer(*initargs)
        _RAY_INIT_KEY = key
    return fn(arg)


def connect_ray(address: str, workers: int = 1):
    """Start (``local``: a Ray instance of ``workers`` CPUs on this machine) or join (``HOST:PORT``,
    ``ray://HOST:PORT``, ``auto``) Ray, once per process; a one-line error if Ray is missing or the cluster
    cannot be reached (checked with a plain TCP connection first, so a wrong address fails in seconds)."""
    import os
    import socket

    from .errors import UserError

    ray = import_ray()
    if ray.is_initialized():
        return ray
    hint = "start one with 'ray start --head' and pass its address, or use --ray-address local"
    if address not in ("local", "auto"):
        hostport = address.split("://", 1)[-1]
        host, _, port = hostport.rpartition(":")
        if not host or not port.isdigit():
            raise UserError(f"--ray-address '{address}' is not HOST:PORT, ray://HOST:PORT, auto or local")
        try:
            socket.create_connection((host, int(port)), timeout=5).close()
        except OSError as e:
            raise UserError(f"cannot reach the Ray cluster at '{address}' ({e.strerror or e}); {hint}") from None
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    try:
        if address == "local":
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
    except (ConnectionError, ValueError, RuntimeError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UserError(f"cannot connect to the Ray cluster at '{address}' ({first}); {hint}") from None
    return ray


class RayPool:
    """``OrderedPool``'s interface over Ray tasks: ``imap`` yields results in submission order (so the one
    writer appends the same lines as with ``--workers``), with up to ``ahead`` tasks per cluster CPU in
    flight. ``address`` is ``local`` (start a Ray instance on this machine with ``workers`` CPUs) or a
    cluster's address (``ray://HOST:10001`` or ``HOST:6379``; every node needs the same ans-debit installed).
    A task's exception is re-raised here as itself."""

    def __init__(self, address: str, workers: int = 1, initializer: Callable | None = None, initargs: tuple = ()):
        import uuid

        self._ray = connect_ray(address, workers)
        self._init = (uuid.uuid4().hex, initializer, initargs)
        self._remote = self._ray.remote(_ray_call)
        self._refs: deque = deque()

    def cpus(self) -> int:
        return max(1, int(self._ray.cluster_resources().get("CPU", 1)))

    def imap(self, fn: Callable, items: Iterable, ahead: int = 2) -> Iterator:
        limit = max(1, ahead) * self.cpus()
        init = self._ray.put(self._init)
        for item in items:
            self._refs.append(self._remote.remote(init, fn, item))
            if len(self._refs) >= limit:
                yield self._get()
        while self._refs:
            yield self._get()

    def _get(self):
        ref = self._refs.popleft()
        try:
            return self._ray.get(ref)
        except self._ray.exceptions.RayTaskError as e:
            cause = e.as_instanceof_cause()
            inner = getattr(e, "cause", None)
            raise (inner if isinstance(inner, BaseException) else cause) from None

    def close(self) -> None:
        for ref in self._refs:
            try:
                self._ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - best effort: the job is pure
                pass
        self._refs.clear()  # Ray itself stays up for the process's next pool (ray.shutdown at exit)


def worker_signals() -> None:
    """In a worker process: the parent handles Ctrl-C; SIGTERM ends it (the parent sees that and stops too)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
