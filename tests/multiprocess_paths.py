"""Every multi-process command of the project, run through the command line in one fresh process after a
parallel torch op on purpose (what loading a checkpoint does in ``run``), each under its own time limit;
used by ``tests/test_multiprocess.py`` (``python tests/multiprocess_paths.py OUT [NAME ...]``).

For each command it writes ``OUT/<name>.json`` (the exit code, the seconds, stderr's last line, whether it
ran out of time) and ``OUT/<name>.stdout``; the command's own output goes to ``OUT/<name>``. A command that
hangs is cut off by SIGALRM (the parent's wait is interrupted and the pool's cleanup kills its workers), so
one hang cannot hide whether the others work."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import sys
import time
from pathlib import Path

LIMIT_S = int(os.environ.get("MP_PATHS_LIMIT_S", "120"))
"""Seconds each command may take (the suite's machine takes well under a third of it)."""

ROOM = Path(__file__).resolve().parent / "data" / "simple_room.glb"
"""The runs' scene: a mesh loads in a fraction of the time a procedural apartment takes to generate."""
RUN = ["--episodes", "2", "--max-steps", "12", "--perception", "oracle", "--up", "z"]
RUN += ["--set", "agent.learned.threads=2", "--set", "agent.correction.threads=2"]
"""The networks on two threads in every process (as on a larger machine): a forked worker hangs in them."""
MAPPERS, POSES = ("learned", "depth", "gt"), ("corrected", "odometry", "gt")
TINY_TRAIN = ["--steps", "2", "--ckpt-every", "1", "--eval-every", "2", "--steps-per-chunk", "1", "--threads", "1"]


def commands(out: Path) -> dict[str, list[str]]:
    """name -> argv; ``-w2`` runs on two worker processes, its twin ``-w1`` (``-w0``: rendering inline, a
    trainer) in this process alone, which the test compares it with."""
    c: dict[str, list[str]] = {}
    run = [*RUN, "--episodes-file", str(out / "room-episodes.json.gz")]
    for m in MAPPERS:
        for p in POSES:
            for w in ("2", "1"):
                c[f"run-{m}-{p}-w{w}"] = ["run", *run, "--mapper", m, "--pose", p, "--workers", w]
    for w in ("2", "1"):
        c[f"sweep-w{w}"] = ["sweep", "--thresholds", "0.3,0.7", *run, "--pose", "corrected", "--workers", w]
    lockstep = ["run", *run, "--mapper", "depth", "--pose", "corrected", "--batch-episodes", "2"]
    c["lockstep-w2"], c["lockstep-w1"] = [*lockstep, "--workers", "2"], lockstep
    for w in ("2", "1"):
        pairs = ["--scenes", "procedural:v1/10000,procedural:v1/10001", "--goals", "2", "--seed", "0", "--workers", w]
        c[f"pairs-w{w}"] = ["pairs", "make", *pairs, "--pairs", "8", "--negatives", "0"]
        c[f"eval-rpev-w{w}"] = ["eval", "rpev", "--predictor", "oracle", *pairs, "--pairs", "8", "--json"]
    data = "--scenes-per-chunk 1 --val-scenes 1 --batch-size 4".split()
    trainers = {
        "croco": ["croco", *"--variant debit-p --goals 2 --val-pairs 8".split(), *data],
        "rpev": ["rpev", *"--variant debit-p --goals 2 --val-pairs 8".split(), *data],
        "mapper": ["mapper", *"--design ans --width 8 --fc-dim 32 --goals 2 --val-frames 8".split(), *data],
        "pose": ["pose", *"--trajectories-per-scene 1 --steps-per-trajectory 8".split(), *data],
    }
    for t, argv in trainers.items():
        c[f"train-{t}-w2"] = ["train", *argv, *TINY_TRAIN, "--workers", "2", "--json"]
    c["train-rpev-w0"] = ["train", *trainers["rpev"], *TINY_TRAIN, "--workers", "0", "--json"]
    for name, argv in c.items():
        argv += ["--out", str(out / name)]
    return c


class _OutOfTime(Exception):
    pass


def _alarm(signum, frame):
    raise _OutOfTime


def main(out: Path, names: list[str]) -> None:
    import torch

    from ans_debit.cli import main as cli

    torch.set_num_threads(max(2, os.cpu_count() or 1))
    float(torch.randn(1 << 22).to(torch.float64).sum())  # the parallel op that poisons a forked child
    out.mkdir(parents=True, exist_ok=True)
    room = out / "room-episodes.json.gz"
    if not room.exists():
        cli(["episodes", "generate", "--scene", str(ROOM), "--up", "z", "--n", "4", "--seed", "0", "--out", str(room)])
    todo = commands(out)
    for name in names or list(todo):
        err, std = io.StringIO(), io.StringIO()
        os.environ["ANS_DEBIT_CACHE"] = str(out / "cache" / name)  # each renders its own views (no shared cache)
        signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(LIMIT_S)
        t, timed_out = time.perf_counter(), False
        try:
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
                code = cli(todo[name])
        except _OutOfTime:
            code, timed_out = None, True
        finally:
            signal.alarm(0)
        lines = err.getvalue().strip().splitlines()
        rec = {
            "code": code,
            "seconds": round(time.perf_counter() - t, 2),
            "timed_out": timed_out,
            "stderr": lines[-1] if lines else "",
            "traceback": "Traceback" in err.getvalue(),
        }
        (out / f"{name}.json").write_text(json.dumps(rec) + "\n")
        (out / f"{name}.stdout").write_text(std.getvalue())


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:])
