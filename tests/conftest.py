import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from ans_debit.cli import ISA_CAPS
from ans_debit.sim import textures as tx
from ans_debit.sim.scene import Lighting, MeshBuilder


def box_room(width=6.0, depth=4.0, height=2.7, wall_t=0.1, obstacles=(), seed=0, scene_id="test:box"):
    """A closed rectangular room [0, width] x [0, depth] (inner faces), walls wall_t thick, optional boxes
    (lo, hi) inside. Textured like the procedural scenes so renders are not flat."""
    rng = np.random.default_rng(seed)
    b = MeshBuilder(rng)
    m = b.material("wall", tx.wallpaper(rng, 128), 2.0)
    f = b.material("floor", tx.wood(rng, 128), 2.0)
    b.box((-wall_t, -0.05, -wall_t), (width + wall_t, 0.0, depth + wall_t), f)
    b.box((-wall_t, height, -wall_t), (width + wall_t, height + 0.05, depth + wall_t), m)
    b.box((-wall_t, 0, -wall_t), (0, height, depth + wall_t), m)
    b.box((width, 0, -wall_t), (width + wall_t, height, depth + wall_t), m)
    b.box((0, 0, -wall_t), (width, height, 0), m)
    b.box((0, 0, depth), (width, height, depth + wall_t), m)
    for lo, hi in obstacles:
        b.box(lo, hi, m)
    return b.build(
        scene_id,
        Lighting(
            positions=np.array([[width / 2, height - 0.3, depth / 2]], np.float32), colors=np.ones((1, 3), np.float32)
        ),
        tri_light=None,
    )


@pytest.fixture(scope="session")
def apartment():
    from ans_debit.sim.scenes import load_scene

    return load_scene("procedural:v1/10000")


@pytest.fixture(scope="session")
def empty_room():
    return box_room()


@pytest.fixture(scope="session")
def small_episode_file(tmp_path_factory, apartment):
    """4 ImageNav episodes (easy, medium, hard, easy) in procedural:v1/10000, as a habitat file."""
    from ans_debit.sim.episodes import generate_episodes, write_episodes
    from ans_debit.sim.render import Renderer

    path = tmp_path_factory.mktemp("eps") / "small.json.gz"
    write_episodes(generate_episodes(apartment, 4, seed=5, renderer=Renderer(apartment), id_prefix="s-"), path)
    return path


def refuse_unsafe(call):
    """The suite's convolution guard: a differentiated call of the pattern that oneDNN's AVX2 kernels get
    wrong (``ans_debit.training.gradcheck.unsafe``) fails the test."""
    from ans_debit.training.gradcheck import unsafe

    if unsafe(call):
        raise AssertionError(
            f"a {call.describe()} is differentiated: oneDNN's AVX2 kernels get its weight gradients wrong; "
            "use perception.blocks.PointwiseConv2d or an NCHW input (ans_debit/training/gradcheck.py)"
        )


@pytest.fixture(autouse=True)
def _no_unsafe_convolution(request):
    """Every convolution that any test differentiates is audited (``refuse_unsafe``), on any machine; tests
    that plant the pattern on purpose are marked ``unsafe_conv``."""
    if request.node.get_closest_marker("unsafe_conv"):
        yield
        return
    from ans_debit.training.gradcheck import conv_audit

    with conv_audit(refuse_unsafe):
        yield


AVX2_CAPS = ISA_CAPS["AVX2"]
AVX2_PASS = "test_the_tests_that_train_pass_on_the_avx2_kernel_path"
avx2_pass_key = pytest.StashKey[tuple]()
AVX2_DIR_ENV = "ANS_DEBIT_AVX2_PASS_DIR"
"""Under pytest-xdist: the folder (made by the controller, inherited by its workers) where the AVX2 pass writes
its log and, once it ends, its exit status."""


def _start_avx2_pass(folder: Path | None = None):
    """The tests marked ``trains`` again in a child pytest (``-n 0``: no xdist workers of its own) with the AVX2
    caps; its output goes to a temporary file, or with ``folder`` to ``folder/log`` and its exit status to
    ``folder/rc`` when it ends (a small wrapper process writes it)."""
    root = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "trains", "-p", "no:cacheprovider", "-n", "0"]
    cmd.append(str(root / "tests"))
    env = {**{k: v for k, v in os.environ.items() if k != AVX2_DIR_ENV}, **AVX2_CAPS}  # (the folder is ours)
    if folder is None:
        log = tempfile.TemporaryFile(mode="w+")
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=root, start_new_session=True)
        return proc, log
    wrap = "import subprocess, sys; rc = subprocess.call(sys.argv[2:]); open(sys.argv[1] + '.tmp', 'w').write(str(rc))"
    wrap += "; __import__('os').replace(sys.argv[1] + '.tmp', sys.argv[1])"
    log = open(folder / "log", "w")
    proc = subprocess.Popen(
        [sys.executable, "-c", wrap, str(folder / "rc"), *cmd],
        stdout=log, stderr=subprocess.STDOUT, env=env, cwd=root, start_new_session=True,
    )  # fmt: skip
    return proc, log


def pytest_configure(config):
    """The xdist controller makes the AVX2 pass's folder before its workers start (they inherit it)."""
    if getattr(config.option, "numprocesses", None) and not hasattr(config, "workerinput"):
        os.environ[AVX2_DIR_ENV] = tempfile.mkdtemp(prefix="ans-debit-avx2-")


def pytest_collection_finish(session):
    """When the AVX2 pass (tests/test_gradients.py) is selected, start it now, in a child process beside the
    rest of the suite (which mostly keeps one of two cores busy); its test waits for it and reads its log.
    (Under pytest-xdist the controller starts it once a worker has collected the test:
    ``pytest_xdist_node_collection_finished``.)"""
    if os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper() == "AVX2" or hasattr(session.config, "workerinput"):
        return  # the whole session already runs on that path (the test says so and skips); or an xdist worker
    if not any(item.name == AVX2_PASS for item in session.items):
        return
    session.config.stash[avx2_pass_key] = _start_avx2_pass()


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_node_collection_finished(node, ids):
    config = node.config
    if os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper() == "AVX2" or avx2_pass_key in config.stash:
        return
    if any(i.split("::")[-1] == AVX2_PASS for i in ids):
        config.stash[avx2_pass_key] = _start_avx2_pass(Path(os.environ[AVX2_DIR_ENV]))


def avx2_pass_result(config, timeout_s: float) -> tuple[int, str]:
    """The AVX2 pass's exit status and output, once it has ended (at most ``timeout_s`` from now)."""
    folder = os.environ.get(AVX2_DIR_ENV) if hasattr(config, "workerinput") else None
    if folder is None:
        proc, log = config.stash[avx2_pass_key]
        rc = proc.wait(timeout=timeout_s)
        log.seek(0)
        return rc, log.read()
    import time

    if not (Path(folder) / "log").exists():  # the controller starts it before any test runs
        raise AssertionError(f"the AVX2 pass was not started (no log in {folder}): the xdist hook did not run")
    rc_file, end = Path(folder) / "rc", time.monotonic() + timeout_s
    while not rc_file.exists():
        if time.monotonic() > end:
            raise TimeoutError(f"the AVX2 pass did not end within {timeout_s:.0f} s (its log: {folder}/log)")
        time.sleep(1.0)
    return int(rc_file.read_text()), (Path(folder) / "log").read_text()


def pytest_unconfigure(config):
    proc, log = config.stash.get(avx2_pass_key, (None, None))
    if proc is not None and proc.poll() is None:  # the suite stopped early (Ctrl-C, -x): stop the pass too
        import signal

        os.killpg(proc.pid, signal.SIGKILL)  # (its own session: the pass and whatever it started)
        proc.wait()
    folder = os.environ.get(AVX2_DIR_ENV)
    if folder and not hasattr(config, "workerinput"):  # the controller made it
        import shutil

        shutil.rmtree(folder, ignore_errors=True)
