"""Every multi-process path started after the parent has run a parallel torch op (GNU OpenMP's pool does not
survive fork: a forked worker hung in its first parallel op): ``run`` and ``sweep`` with ``--workers 2`` for
every mapper x pose combination, lockstep on workers, ``pairs make`` and ``eval rpev`` with rendering workers,
and the four trainers' data workers, each under a time limit (``tests/multiprocess_paths.py``), each giving
what one process gives. The watchdog's own tests are in ``test_workers.py``."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.multiprocess_paths import MAPPERS, POSES, commands
from tests.multiprocess_paths import ROOM as ROOM_MESH

ROOT = Path(__file__).resolve().parents[1]
LIMIT_S = 60
"""Per command; the slowest takes about 10 s on the suite's 2-core machine."""


@pytest.fixture(scope="module")
def paths(tmp_path_factory):
    """Every command of ``multiprocess_paths.py``, in two script processes side by side (each poisons its own
    OpenMP pool first, then runs every other command), the room's episodes made once beforehand."""
    out = tmp_path_factory.mktemp("mp")
    env = {**os.environ, "MP_PATHS_LIMIT_S": str(LIMIT_S), "ANS_DEBIT_WORKER_STALL_S": "20"}
    room = ["episodes", "generate", "--scene", str(ROOM_MESH), "--up", "z", "--n", "4", "--seed", "0"]
    subprocess.run(
        [sys.executable, "-m", "ans_debit.cli", *room, "--out", str(out / "room-episodes.json.gz")],
        env=env, cwd=ROOT, timeout=300, capture_output=True,
    )  # fmt: skip
    names = list(commands(out))
    script = [sys.executable, str(ROOT / "tests" / "multiprocess_paths.py"), str(out)]
    procs = [subprocess.Popen([*script, *names[k::2]], env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL) for k in range(2)]  # fmt: skip
    for p in procs:
        try:
            p.wait(timeout=900)
        except subprocess.TimeoutExpired:
            p.kill()  # the commands that did not report are failures below
            p.wait()
    return out


def _finished(out: Path, name: str) -> Path:
    rep = out / f"{name}.json"
    assert rep.exists(), f"{name}: no report (the whole script ran out of time)"
    r = json.loads(rep.read_text())
    assert not r["timed_out"], f"{name} hung: cut off after {r['seconds']} s"
    assert r["code"] == 0 and not r["traceback"], f"{name}: exit {r['code']}: {r['stderr']}"
    return out / name


def _same_lines(a: Path, b: Path) -> None:
    la, lb = (a / "episodes.jsonl").read_text(), (b / "episodes.jsonl").read_text()
    assert la.count("\n") == 2 and la == lb
    assert (a / "summary.json").read_text() == (b / "summary.json").read_text()


@pytest.mark.parametrize("mapper", MAPPERS)
@pytest.mark.parametrize("pose", POSES)
def test_run_with_two_workers_after_torch_gives_the_lines_of_one_process(paths, mapper, pose):
    _same_lines(_finished(paths, f"run-{mapper}-{pose}-w2"), _finished(paths, f"run-{mapper}-{pose}-w1"))


def test_sweep_and_lockstep_on_workers_give_the_lines_of_one_process(paths):
    two, one = _finished(paths, "sweep-w2"), _finished(paths, "sweep-w1")
    for t in ("T_0.30", "T_0.70"):
        _same_lines(two / t, one / t)
    _same_lines(_finished(paths, "lockstep-w2"), _finished(paths, "lockstep-w1"))


def test_pairs_and_eval_with_rendering_workers_equal_one_process(paths):
    two, one = _finished(paths, "pairs-w2"), _finished(paths, "pairs-w1")
    a, b = np.load(two / "pairs.npz"), np.load(one / "pairs.npz")
    assert sorted(a.files) == sorted(b.files) and len(a["v"]) == 8
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    _finished(paths, "eval-rpev-w2"), _finished(paths, "eval-rpev-w1")
    ea, eb = (json.loads((paths / f"eval-rpev-w{w}.stdout").read_text()) for w in (2, 1))
    assert ea["pairs"] == 8 and ea == eb


@pytest.mark.parametrize("trainer", ["croco", "rpev", "mapper", "pose"])
def test_trainers_with_data_workers_finish(paths, trainer):
    run = _finished(paths, f"train-{trainer}-w2")
    assert (run / "model.safetensors").exists() and (run / "eval.csv").read_text().count("\n") == 2


def test_a_trainer_learns_on_data_workers_what_it_learns_rendering_inline(paths):
    from safetensors.numpy import load_file

    two, inline = _finished(paths, "train-rpev-w2"), _finished(paths, "train-rpev-w0")
    wa, wb = load_file(two / "model.safetensors"), load_file(inline / "model.safetensors")
    assert wa.keys() == wb.keys() and wa
    for k in wa:
        np.testing.assert_array_equal(wa[k], wb[k], err_msg=k)
    assert (two / "eval.csv").read_text() == (inline / "eval.csv").read_text()


def test_every_multi_process_command_is_covered():
    """A command added to the script is checked by a test above (names are the tests' contract)."""
    names = set(commands(Path("/x")))
    run = {f"run-{m}-{p}-w{w}" for m in MAPPERS for p in POSES for w in (1, 2)}
    rest = {f"{n}-w{w}" for n in ("sweep", "lockstep", "pairs", "eval-rpev") for w in (1, 2)}
    train = {f"train-{t}-w2" for t in ("croco", "rpev", "mapper", "pose")} | {"train-rpev-w0"}
    assert names == run | rest | train
