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
