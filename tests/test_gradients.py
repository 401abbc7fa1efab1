"""Right gradients on every x86 CPU (ans_debit.training.gradcheck): oneDNN's AVX2 kernels get a strided 1 x 1
convolution of a channels-last input with few channels wrong (weight gradients off, or an abort), which is
the path of every CPU without AVX-512. These tests check the fix, the check itself against a planted
revert of the fix, the audit, and run the suite's training tests again on the AVX2 kernel path."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from ans_debit.cli import ISA_CAPS, main
from ans_debit.training import gradcheck
from perception.blocks import PointwiseConv2d

ROOT = Path(__file__).resolve().parents[1]
AVX2 = ISA_CAPS["AVX2"]


@pytest.mark.trains
def test_every_trainable_model_differentiates_like_torchs_own_kernels():
    r = gradcheck.check_isolated(threads=(1, 2))
    failing = [c for c in r["cases"] if not c["ok"]]
    assert not failing, json.dumps(failing, indent=1)[:4000]
    assert sorted(c["case"] for c in r["cases"]) == sorted(2 * [c.name for c in gradcheck.cases()])
    for c in r["cases"]:  # every model was differentiated through convolutions, every parameter compared
        assert c["convolutions"] > 0 and c["parameters_compared"] > 4, c["case"]
        assert c["max_grad_rel_error"] < c["tolerance"] == 0.03, c["case"]


@pytest.mark.parametrize(
    "stride, size, channels_last", [(1, 9, False), (2, 9, True), (2, 10, False), (3, 11, True), (4, 16, True)]
)
def test_pointwise_convolution_is_the_strided_1x1_convolution(stride, size, channels_last):
    """Against torch's own float64 convolution (no oneDNN): the same output, input and weight gradients."""
    torch.manual_seed(stride)
    pw = PointwiseConv2d(5, 7, stride, bias=True)
    ref = nn.Conv2d(5, 7, 1, stride).double()
    ref.load_state_dict({k: v.double() for k, v in pw.state_dict().items()})
    assert list(pw.state_dict()) == list(ref.state_dict())  # the same parameter names: checkpoints load
    x = torch.randn(3, 5, size, size + 1)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    x64 = x.detach().double().contiguous().requires_grad_()  # NCHW: the reference is torch's own kernel
    x.requires_grad_()
    y, y64 = pw(x), ref(x64)
    assert y.shape == y64.shape == (3, 7, -(-size // stride), -(-(size + 1) // stride))
    g = torch.randn(y.shape)
    y.backward(g)
    y64.backward(g.double())
    assert torch.allclose(y.double(), y64, atol=1e-5)
    assert torch.allclose(x.grad.double(), x64.grad, atol=1e-5)
    assert torch.allclose(pw.weight.grad.double(), ref.weight.grad, rtol=1e-4, atol=1e-4)
    assert torch.allclose(pw.bias.grad.double(), ref.bias.grad, rtol=1e-4, atol=1e-4)


@pytest.mark.unsafe_conv
def test_the_audit_names_only_the_faulty_pattern():
    x = torch.randn(2, 4, 16, 16, requires_grad=True)
    xl = x.detach().contiguous(memory_format=torch.channels_last).requires_grad_()
    with gradcheck.conv_audit() as calls:
        nn.Conv2d(4, 8, 1, 2)(xl)  # the pattern
        PointwiseConv2d(4, 8, 2)(xl)  # the fix: a stride-1 call on the subsampled input
        nn.Conv2d(4, 8, 1, 2)(x)  # NCHW
        nn.Conv2d(4, 8, 1, 1)(xl)  # stride 1
        nn.Conv2d(4, 8, 3, 2)(xl)  # 3 x 3
        nn.Conv2d(32, 8, 1, 2)(torch.randn(2, 32, 16, 16).contiguous(memory_format=torch.channels_last))
        with torch.no_grad():
            nn.Conv2d(4, 8, 1, 2)(xl)  # no backward: not recorded
    assert [gradcheck.unsafe(c) for c in calls] == [True, False, False, False, False, False]
    assert calls[0].describe() == "1x1 convolution, stride 2x2, 4 input channels, channels-last input"
    assert calls[1].stride == (1, 1) and calls[2].channels_last is False
    # the suite's own guard (conftest) refuses the pattern with a message that says what to do
    from conftest import refuse_unsafe

    with gradcheck.conv_audit(refuse_unsafe), pytest.raises(AssertionError, match="use perception.blocks.Pointw"):
        nn.Conv2d(4, 8, 1, 2)(xl)
    with gradcheck.conv_audit(refuse_unsafe):
        PointwiseConv2d(4, 8, 2)(xl)
    import torch.nn.functional as F

    assert F.conv2d is torch.conv2d  # the audit put the function back


def _run(cmd: list[str], env: dict, timeout_s: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=timeout_s)


PLANT = textwrap.dedent(
    """
    import json, sys
    import torch
    from torch import nn
    from perception import blocks
    if sys.argv[2] == "revert":
        blocks.PointwiseConv2d.forward = nn.Conv2d.forward  # the fix reverted: oneDNN gets the strided call
    from ans_debit.training.gradcheck import check_in_process
    (r,) = check_in_process(["mapper-ans-w4"], int(sys.argv[1]))
    print("RESULT " + json.dumps(r))
    """
)


@pytest.mark.parametrize("threads", [1, 2])
def test_the_check_fails_with_the_fix_reverted_on_the_avx2_path(threads):
    """With the fix reverted, the mapper of the training test (width 4) either aborts or spins in oneDNN's
    kernel, or its case fails: its convolutions are audited as unsafe, whatever the machine's kernels
    compute. (The wrong numbers themselves come and go: the kernel writes past its workspace, so what it
    returns depends on what lies there; in-process runs measured 0.29 and 0.8-0.9 of the weight gradient's
    norm, standalone runs of the issue's convolution mostly spin. Not marked ``trains``: it sets the AVX2
    caps itself.)"""
    env = {**os.environ, **AVX2}
    try:
        reverted = _run([sys.executable, "-c", PLANT, str(threads), "revert"], env, timeout_s=30)
    except subprocess.TimeoutExpired:
        reverted = None  # oneDNN's kernel spun: the fault, seen another way
    lines = [json.loads(s[7:]) for s in reverted.stdout.splitlines() if s.startswith("RESULT ")] if reverted else []
    if reverted is None:
        pass
    else:
        # rc 0: the case ran and must fail. rc < 0: oneDNN's kernel wrote past its workspace and glibc
        # aborted or the process segfaulted, before the case ended or after it printed (at exit, when the
        # corrupted heap is freed); whatever it printed must still be the failing case.
        assert reverted.returncode <= 0, reverted.stderr[-500:]
        assert lines or reverted.returncode < 0, reverted.stderr[-500:]
        for r in lines:
            assert not r["ok"] and any("4 input channels, channels-last" in u for u in r["unsafe_convolutions"]), r
    fixed = _run([sys.executable, "-c", PLANT, str(threads), "keep"], env)
    assert fixed.returncode == 0, fixed.stderr[-2000:]
    (r,) = [json.loads(s[7:]) for s in fixed.stdout.splitlines() if s.startswith("RESULT ")]
    assert r["ok"] and not r["unsafe_convolutions"], r


def test_the_commands_refuse_bad_input_with_one_line(capsys):
    for argv, what in [
        (["check", "gradients", "--isa", "AVX9"], "--isa 'AVX9' is not one of native, AVX2, AVX, SSE41"),
        (["check", "gradients", "--cases", "mapper-x"], "--cases: unknown case 'mapper-x'; choose from mapper-shipped"),
        (["check", "gradients", "--threads", "1,two"], "--threads '1,two' must be a comma list of positive integers"),
        (["bench", "train", "--models", "mapper,planner"], "unknown model 'planner' for bench train; choose from"),
    ]:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("ans-debit: error: ") and what in err and err.count("\n") == 1, err


def test_check_gradients_and_bench_train_print_json(capsys):
    assert main(["check", "gradients", "--cases", "pose-fc64", "--threads", "1", "--isa", "native,AVX2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] and [r["isa"] for r in out["runs"]] == ["native", "AVX2"]
    assert out["runs"][1]["machine"]["ONEDNN_MAX_CPU_ISA"] == "AVX2"
    assert [c["case"] for c in out["runs"][0]["cases"]] == ["pose-fc64"]
    assert main(["bench", "train", "--models", "pose", "--steps", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    pose = res["models"]["pose"]
    assert pose["batch_size"] == 64 and pose["steps_per_s"] > 0 and res["threads"] == 1
    assert pose["samples_per_s"] == pytest.approx(64 * pose["steps_per_s"], rel=0.01)


def test_the_tests_that_train_pass_on_the_avx2_kernel_path(request):
    """The tests marked ``trains`` again, with oneDNN, ATen and MKL capped at AVX2: the path of AMD and older
    Intel CPUs, exercised on every machine that runs the suite (an AVX-512 CI machine included). The pass
    is started when collection ends (conftest), beside the rest of the suite; this test waits for it."""
    from conftest import AVX2_CAPS, avx2_pass_result

    if os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper() == "AVX2":
        pytest.skip("this whole session already runs on the AVX2 kernel path (ONEDNN_MAX_CPU_ISA=AVX2)")
    assert AVX2_CAPS == AVX2
    rc, out = avx2_pass_result(request.config, 1800)
    tail = out.strip().splitlines()[-1] if out.strip() else ""
    assert rc == 0, out[-6000:]
    assert " passed" in tail and "failed" not in tail and "error" not in tail, tail
    assert int(tail.split(" passed")[0].split()[-1]) >= 10, tail  # the marked tests ran


def test_the_check_covers_every_model_kind_at_its_shipped_configuration():
    names = {c.name: c for c in gradcheck.cases()}
    for kind in ("mapper", "pose", "debit"):
        assert any(c.kind == kind and "shipped" in c.name for c in names.values()), kind
    shipped = names["mapper-shipped"].config
    assert shipped["width"] == 32 and shipped["design"] == "bev"  # read from the shipped card
    assert names["mapper-ans-shipped"].config["design"] == "ans"  # the previous default, shipped beside it
    rng = np.random.default_rng(0)
    t = gradcheck.build(names["mapper-ans-w4"])
    b = t.batch(rng, 2)
    assert b["rgb"].dtype == torch.uint8 and b["rgb"].shape == (2, 112, 112, 3)
    x = t.prepare(t.model, b)["x"]
    assert x.is_contiguous(memory_format=torch.channels_last)  # the real input path: permuted frames
