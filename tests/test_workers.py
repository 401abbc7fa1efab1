"""The ordered worker pool: results in submission order, exceptions carried back, a killed worker reported
instead of a parent that hangs (multiprocessing.Pool's shared lock deadlocks there), workers that start
safely after torch ran in the parent (a forked one hung), and the watchdog that ends the wait on a stopped
or hung worker with an error naming its job."""

import os
import signal
import threading
import time

import pytest

from ans_debit.base.errors import Terminated, UserError
from ans_debit.base.workers import STALL_ENV, OrderedPool, WorkerDied, WorkerHung, default_threads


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


def test_a_job_exception_names_its_job_and_where_the_worker_raised_it():
    """The parent's traceback ends at ``get()``: the exception carries the worker's frames (the line that
    raised) and the job's name, so a failing training chunk says which one it was."""
    with OrderedPool(1, describe=lambda a: f"training chunk {a}") as pool:
        with pytest.raises(KeyError) as info:
            list(pool.imap(_fail, range(6)))
    notes = "\n".join(getattr(info.value, "__notes__", []))
    assert "training chunk 3" in notes and "test_workers.py" in notes and 'raise KeyError(f"job {x}")' in notes, notes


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


# ------------------------------------------------------------------------ start method and watchdog
def _load_pose_estimator(_):
    """What hung in a forked worker: a checkpoint loaded with torch on two threads."""
    import torch

    from mapping.checkpoints import WEIGHTS, load_model
    from mapping.pose_estimator import PoseEstimator, PoseEstimatorConfig

    load_model(WEIGHTS / "pose-estimator.safetensors", "pose", PoseEstimatorConfig, PoseEstimator)
    return torch.get_num_threads()


def _in_time(fn, timeout_s=60):
    """``fn()`` in a thread: its result or its exception, or a failure if it has not returned within
    ``timeout_s`` (so that a watchdog that does not fire fails the test instead of hanging the suite)."""
    box = []

    def call():
        try:
            box.append(("ok", fn()))
        except BaseException as e:  # noqa: BLE001 - re-raised below
            box.append(("err", e))

    t = threading.Thread(target=call, daemon=True)
    t.start()
    t.join(timeout_s)
    assert box, f"no answer within {timeout_s} s (a hung worker)"
    status, value = box[0]
    if status == "err":
        raise value
    return value


def test_workers_start_safely_after_the_parent_ran_a_parallel_torch_op(monkeypatch):
    import torch

    monkeypatch.setenv(STALL_ENV, "20")
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        float(torch.randn(1 << 22).to(torch.float64).sum())  # GNU OpenMP's pool now exists here

        with OrderedPool(2, threads=2) as pool:  # started from this thread, the one whose pool exists
            assert _in_time(lambda: list(pool.imap(_load_pose_estimator, range(4)))) == [2, 2, 2, 2]
    finally:
        torch.set_num_threads(before)


def _env_and_threads(key):
    import torch

    return os.environ.get(key), torch.get_num_threads()


def test_each_worker_takes_the_parents_environment_and_its_own_thread_count(monkeypatch):
    with OrderedPool(1) as pool:  # the fork server is up before the variable is set
        pool.submit(_pid, None)
        pool.get()
    monkeypatch.setenv("ANS_DEBIT_TEST_MARK", "set-late")
    with OrderedPool(2, threads=1) as pool:
        assert list(pool.imap(_env_and_threads, ["ANS_DEBIT_TEST_MARK"] * 2)) == [("set-late", 1)] * 2
    assert default_threads(1) == (os.cpu_count() or 1) and default_threads(10_000) == 1


def _stop_self(_):
    os.kill(os.getpid(), signal.SIGSTOP)
    return "resumed"


def _sleep(s):
    time.sleep(s)
    return "slept"


def _spin(s):
    t = time.process_time()
    while time.process_time() - t < s:
        pass
    return "spun"


def _beat_then_stop(_):
    from ans_debit.base.workers import beat

    beat()
    os.kill(os.getpid(), signal.SIGSTOP)


def test_a_stopped_worker_is_reported_within_the_limit_naming_its_job(monkeypatch):
    monkeypatch.setenv(STALL_ENV, "1.5")
    pool = OrderedPool(2, describe=lambda a: f"the job of {a!r}")
    try:
        pool.submit(_spin, 0.1)
        pool.submit(_stop_self, "episode 7")
        assert pool.get() == "spun"
        t = time.monotonic()
        with pytest.raises(WorkerHung, match=r"running the job of 'episode 7' made no progress for \d+ s \(stopped"):
            _in_time(pool.get, 30)
        assert 1.5 <= time.monotonic() - t < 10
    finally:
        _closes_in_time(pool)


def test_a_waiting_worker_is_hung_and_a_busy_one_is_not(monkeypatch):
    """Progress is CPU time, not the clock: a job computing for twice the limit is no hang, one asleep is."""
    monkeypatch.setenv(STALL_ENV, "1")
    with OrderedPool(1) as pool:
        pool.submit(_spin, 2.5)
        assert pool.get() == "spun"
        pool.submit(_sleep, 30)
        with pytest.raises(WorkerHung, match="waiting"):
            _in_time(pool.get, 20)


def test_without_proc_only_a_job_that_beats_is_judged(monkeypatch):
    import ans_debit.base.workers as w

    monkeypatch.setenv(STALL_ENV, "1")
    monkeypatch.setattr(w, "process_state", lambda pid: None)
    with OrderedPool(1) as pool:
        pool.submit(_sleep, 2.5)  # never beats: cannot be judged without /proc, so it is waited for
        assert pool.get() == "slept"
    with OrderedPool(1) as pool:
        pool.submit(_beat_then_stop, None)
        with pytest.raises(WorkerHung):
            _in_time(pool.get, 20)


def test_a_killed_worker_names_its_job():
    pool = OrderedPool(1, describe=lambda a: f"episode {a[1]}")
    try:
        pool.submit(_kill_self, ("x", 3))
        with pytest.raises(WorkerDied, match=r"running episode 3 was killed by signal 9"):
            _in_time(pool.get, 30)
    finally:
        _closes_in_time(pool)


def _kill_self(arg):
    os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.parametrize("raw", ["abc", "0", "-3", "inf", "nan"])
def test_a_bad_stall_limit_is_a_one_line_error(monkeypatch, raw):
    monkeypatch.setenv(STALL_ENV, raw)
    with pytest.raises(UserError, match=f"{STALL_ENV}=.* is not a number of seconds above 0; unset it"):
        OrderedPool(1)
