"""Worker processes that return results in submission order and survive their workers being killed.

``multiprocessing.Pool`` shares one lock among its workers for reading jobs; an idle worker holds it while
it waits, so a worker killed by a signal (``kill -TERM -PGID``, a service manager stopping the process
group, the OOM killer) leaves the lock held and ``Pool.terminate()`` blocks forever, with the parent unable
to save its state. Here each worker has a pipe of its own and shares no lock: job k goes to worker
k mod n, every worker answers in order, so the parent reads result k from worker k mod n. A dead worker is
seen as end of file on its pipe: killed by SIGINT or SIGTERM it is reported as that interruption
(``Terminated``), so the parent saves and exits as if it had received the signal itself; dead otherwise,
it is a ``WorkerDied`` error. ``close()`` kills the workers (their jobs are pure: nothing is lost).
"""

from __future__ import annotations

import signal
from collections import deque
from collections.abc import Callable, Iterable, Iterator

from .errors import Terminated, begin_stop


class WorkerDied(RuntimeError):
    """A worker process ended without answering."""


def _loop(conn, initializer, initargs) -> None:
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
            reply = ("err", e)
        try:
            conn.send(reply)
        except Exception as e:  # an unpicklable result or exception
            conn.send(("err", RuntimeError(f"a worker's answer could not be sent back: {e!r}")))


class OrderedPool:
    """``workers`` processes (fork); ``submit`` jobs, ``get`` their results in submission order."""

    def __init__(self, workers: int, initializer: Callable | None = None, initargs: tuple = ()):
        import multiprocessing as mp

        if workers < 1:
            raise ValueError(f"workers must be at least 1, not {workers}")
        ctx = mp.get_context("fork")
        self._procs, self._conns = [], []
        for _ in range(workers):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_loop, args=(child, initializer, initargs), daemon=True)
            p.start()
            child.close()
            self._procs.append(p)
            self._conns.append(parent)
        self._pending: deque[int] = deque()
        self._next = 0

    @property
    def pending(self) -> int:
        return len(self._pending)

    def submit(self, fn: Callable, arg) -> None:
        w = self._next % len(self._procs)
        self._next += 1
        try:
            self._conns[w].send((fn, arg))
        except (BrokenPipeError, OSError):
            pass  # a dead worker: its get() reports it, in order
        self._pending.append(w)

    def get(self):
        """The result of the oldest pending job (its exception, re-raised)."""
        w = self._pending.popleft()
        try:
            status, value = self._conns[w].recv()
        except (EOFError, OSError):
            self._died(w)
        if status == "err":
            raise value
        return value

    def _died(self, w: int):
        p = self._procs[w]
        p.join(timeout=5)
        code = p.exitcode
        if code is not None and -code in (signal.SIGINT, signal.SIGTERM):
            begin_stop()
            raise Terminated(-code)
        raise WorkerDied(f"a worker process died (exit code {code}); its job was not done")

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
            except (BrokenPipeError, OSError):
                pass
        for p in self._procs:
            if p.is_alive():
                p.kill()
        for p, c in zip(self._procs, self._conns):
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
