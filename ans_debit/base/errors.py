"""The exceptions the command line turns into exit statuses."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in the command line or its inputs: printed as one line (``ans-debit: error: ...``), exit 2."""


class Terminated(BaseException):
    """SIGTERM arrived: handled like Ctrl-C (the summary of what is finished is written), exit 143."""

    def __init__(self, signum: int = 15):
        super().__init__(f"terminated by signal {signum}")
        self.signum = signum


_stopping = False
_requested: BaseException | None = None


def begin_stop() -> bool:
    """Mark the process as stopping (a signal, or a worker killed by one); True the first time. The command
    line's signal handlers raise only the first time, so that the signal a process group receives twice
    over (once itself, once seen through a dead worker) cannot interrupt the cleanup that saves its work."""
    global _stopping
    first, _stopping = not _stopping, True
    return first


def reset_stop() -> None:
    global _stopping, _deferred, _defer_depth, _requested
    _stopping, _deferred, _defer_depth, _requested = False, None, 0, None


def raise_if_stop_requested() -> None:
    """Raise the interruption a signal asked for, if any. Loops call this between episodes (or training
    steps): a handler's exception raised inside a library's callback can be swallowed there, and since a
    second signal is ignored while stopping (``begin_stop``), the loop would otherwise run to its end."""
    if _requested is not None and not _defer_depth:
        raise _requested


_defer_depth = 0
_deferred: BaseException | None = None


def defer(exc: BaseException) -> bool:
    """Called by a signal handler: inside ``uninterrupted()`` keep ``exc`` for its end (True), else False.
    Either way ``exc`` is remembered for ``raise_if_stop_requested``."""
    global _deferred, _requested
    _requested = _requested or exc
    if _defer_depth:
        _deferred = _deferred or exc
        return True
    return False


class uninterrupted:
    """A block a signal must not cut in half (writing a summary): the interruption is raised at its end, or,
    with ``raise_at_exit=False`` (a training step: its log row, evaluation and checkpoint still belong to
    it), at the caller's next ``raise_if_stop_requested``."""

    def __init__(self, raise_at_exit: bool = True):
        self.raise_at_exit = raise_at_exit

    def __enter__(self):
        global _defer_depth
        _defer_depth += 1

    def __exit__(self, *exc):
        global _defer_depth, _deferred
        _defer_depth -= 1
        if not _defer_depth and _deferred is not None:
            pending, _deferred = _deferred, None
            if exc[0] is None and self.raise_at_exit:
                raise pending
        return False


class WorkerError(RuntimeError):
    """A worker process died or stopped answering (``ans_debit.base.workers``). The command line prints it as one
    line and exits 1: not the user's mistake, but no traceback either; what was finished is kept."""
