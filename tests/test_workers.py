"""The ordered worker pool: results in submission order, exceptions carried back, and a killed worker
reported instead of a parent that hangs (multiprocessing.Pool's shared lock deadlocks there)."""

import os
import signal
import threading
import time

import pytest

from ans_debit.errors import Terminated
from ans_debit.workers import OrderedPool, WorkerDied


def _slow_square(x):
    time.sleep(0.02 * (x % 3))  # later jobs often finish first
    return x * x, os.getpid()


def _fail(x):
    if x == 3:
        raise KeyError(f"job {x}")
    return x


def _suicide(sig):
    os.kill(os.getpid(), sig)
    time.sleep(10)


def _pid(_):
    return os.getpid()


def _ignore_sigint():
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _closes_in_time(pool, timeout_s=30):
    done = threading.Event()
    threading.Thread(target=lambda: (pool.close(), done.set()), daemon=True).start()
    assert done.wait(timeout_s), "close() hung after a worker died"


def test_results_come_back_in_order_from_every_worker():
    with OrderedPool(3) as pool:
        out = list(pool.imap(_slow_square, range(20), ahead=2))
    assert [v for v, _ in out] == [x * x for x in range(20)]
    assert len({pid for _, pid in out}) == 3 and os.getpid() not in {pid for _, pid in out}


def test_a_job_exception_is_raised_in_the_parent_with_its_type():
    with OrderedPool(2) as pool:
        got = []
        with pytest.raises(KeyError, match="job 3"):
            for v in pool.imap(_fail, range(6)):
                got.append(v)
    assert got == [0, 1, 2]


def test_the_initializer_runs_in_each_worker():
    with OrderedPool(2, initializer=_ignore_sigint) as pool:
        pool.submit(signal.getsignal, signal.SIGINT)
        pool.submit(signal.getsignal, signal.SIGINT)
        assert pool.get() == signal.SIG_IGN and pool.get() == signal.SIG_IGN


@pytest.mark.parametrize("sig,error", [(signal.SIGTERM, Terminated), (signal.SIGKILL, WorkerDied)])
def test_a_killed_worker_is_reported_and_close_does_not_hang(sig, error):
    pool = OrderedPool(2)
    pool.submit(_slow_square, 1)
    pool.submit(_suicide, sig)  # worker 1 dies without answering
    pool.submit(_slow_square, 2)
    assert pool.get()[0] == 1
    with pytest.raises(error):
        pool.get()
    _closes_in_time(pool)


def test_an_idle_worker_killed_from_outside_does_not_hang_the_parent():
    """The case that deadlocks multiprocessing.Pool: a worker waiting for work is killed (a signal sent to
    the whole process group)."""
    pool = OrderedPool(2)
    pool.submit(_pid, None)
    pool.submit(_pid, None)
    pids = [pool.get(), pool.get()]
    os.kill(pids[1], signal.SIGTERM)
    time.sleep(0.3)
    pool.submit(_slow_square, 0)
    pool.submit(_slow_square, 1)
    assert pool.get()[0] == 0
    with pytest.raises(Terminated):
        pool.get()
    _closes_in_time(pool)


def test_zero_workers_is_refused():
    with pytest.raises(ValueError, match="at least 1"):
        OrderedPool(0)
