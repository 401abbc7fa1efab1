"""Gradient checks of every trainable model on this machine's CPU kernels (``ans-debit check gradients``).

Why. torch's CPU convolutions go to oneDNN, which picks its kernels by the instruction sets of the CPU it
runs on: AVX-512 kernels on recent Intel, AVX2 kernels on AMD and older Intel (``ONEDNN_MAX_CPU_ISA=AVX2``
takes that path on any x86 CPU). oneDNN 3.x's AVX2 1 x 1 backward-weights kernel gets a strided 1 x 1
convolution of a channels-last input with fewer than 8 input channels wrong: weight gradients off by 10-110%
of their scale with two threads, an abort ("double free or corruption") or a segmentation fault with one,
and a hang in some sizes. Its forward pass and the input gradients are right, so nothing but training shows it.

What. A ``Case`` is a trainable model at one configuration (the shipped checkpoints' configurations, the
training commands' defaults and every configuration the test suite trains), with the project's real input
path (uint8 frames through the model's own ``preprocess``, pose-estimator inputs from
``training.pose.inputs``), its real loss and its real optimiser. ``check_case`` runs one forward-backward pass
with oneDNN (torch's default) and the same pass with oneDNN disabled (torch's own im2col + BLAS
convolutions, the reference), from the same weights, batch and dropout masks, and compares every parameter's
gradient: relative error ||g - g_ref|| / max(||g_ref||, ``GRAD_FLOOR`` ||G_ref||) per parameter tensor, where
G_ref is the whole model's reference gradient. The floor is for gradients that are zero by construction and
so pure rounding noise in both passes: the bias of a cross-attention's key projection adds the same number
to every key of a query, which the softmax ignores (``projk.bias``, relative error 0.7-1.4 of its own
noise-sized norm); a tensor whose gradient is below 1/1000 of the model's moves nothing an optimiser step
would notice, and its error is measured against that floor.

Tolerance, ``GRAD_RTOL`` = 0.03. Two float32 passes that add the same numbers in another order differ, and
in the mapper's deep batch-normalised stacks the difference is large for float32: the gradients of the
depth design's U-Net, trained on an L1 loss whose per-pixel terms of +-1/N nearly cancel, move by up to
1.1e-2 of a tensor's norm between two correct passes, and the shipped ``ans`` mapper's by up to 4.5e-3.
Measured on AMD EPYC (Zen 3) over every case, oneDNN against torch's own kernels at 1 and 2 threads with
the kernels uncapped and capped at AVX2, AVX and SSE4.1, and for the mapper cases each pass against the
same pass on the batch in another order: no correct pair of passes differed by more than 1.1e-2, and the
pose estimator and DEBiT cases stay below 2e-5. oneDNN's fault moves the weight gradient of the
convolution it hits by 0.29-1.1 of its norm at stride 2 (the mapper's shortcuts) and 0.09 at stride 4.
0.03 is about three times the largest correct difference and a tenth of the fault at stride 2; the audit
below catches the pattern whatever the numbers.

Convolution audit. Independently of the machine, ``conv_audit`` records every 2-D convolution a pass calls
(input channels, kernel, stride, padding, whether the input is channels-last) and ``unsafe`` names the calls
of the faulty pattern (1 x 1 kernel, stride above 1, channels-last input, fewer than 16 input channels:
the AVX-512 kernels' block is 16, so the bound covers both families). A case fails on such a call even on a
machine whose kernels are right, so a model added later that reintroduces the pattern is caught on AVX-512
CI too. The test suite applies the same audit to every convolution of every test.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

GRAD_RTOL = 0.03
"""Largest relative gradient error accepted per parameter tensor (module docstring)."""
GRAD_FLOOR = 1e-3
"""A parameter's gradient error is relative to the larger of its own gradient's norm and this fraction of the
whole model's gradient norm (module docstring)."""
LOSS_RTOL = 1e-4
"""Largest relative difference of the loss between the two passes."""


# ------------------------------------------------------------------------------------ the machine
def cpu_path() -> dict:
    """What decides the CPU kernels here: the CPU, its vector extensions, the oneDNN version, the caps set
    in the environment (``ONEDNN_MAX_CPU_ISA``, ``ATEN_CPU_CAPABILITY``, ``MKL_ENABLE_INSTRUCTIONS``) and
    ATen's own dispatch level."""
    import torch

    model, flags = "", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and not model:
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags") and not flags:
                    flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    m = re.search(r"(?:oneDNN|MKL-DNN) v([0-9.]+)", torch.__config__.show())
    return {
        "cpu": model,
        "avx512f": "avx512f" in flags,
        "avx2": "avx2" in flags,
        "onednn": m.group(1) if m else None,
        "torch": torch.__version__,
        "aten_capability": torch.backends.cpu.get_cpu_capability(),
        "threads": torch.get_num_threads(),
        **{k: os.environ.get(k) for k in ("ONEDNN_MAX_CPU_ISA", "ATEN_CPU_CAPABILITY", "MKL_ENABLE_INSTRUCTIONS")},
    }


# ------------------------------------------------------------------------------ convolution audit
@dataclass(frozen=True)
class ConvCall:
    """One 2-D convolution call: input channels, kernel (h, w), stride (h, w), padding, and whether the
    input was channels-last (not contiguous in NCHW)."""

    cin: int
    kernel: tuple[int, int]
    stride: tuple[int, int]
    padding: str
    channels_last: bool

    def describe(self) -> str:
        layout = "channels-last" if self.channels_last else "NCHW"
        return (
            f"{self.kernel[0]}x{self.kernel[1]} convolution, stride {self.stride[0]}x{self.stride[1]}, "
            f"{self.cin} input channels, {layout} input"
        )


def unsafe(call: ConvCall) -> bool:
    """The pattern oneDNN's 1 x 1 backward-weights kernels get wrong (module docstring)."""
    return call.kernel == (1, 1) and max(call.stride) > 1 and call.channels_last and call.cin < 16


def _pair(v) -> tuple[int, int]:
    return (int(v), int(v)) if isinstance(v, int) else (int(v[0]), int(v[1]))


@contextlib.contextmanager
def conv_audit(on_call: Callable[[ConvCall], None] | None = None) -> Iterator[list[ConvCall]]:
    """Within the block, every ``torch.nn.functional.conv2d`` call (what ``nn.Conv2d`` calls) of an input
    that takes part in autograd is appended to the yielded list and passed to ``on_call`` (which may raise)."""
    import torch
    from torch.nn import functional as F

    calls: list[ConvCall] = []
    original = F.conv2d

    def audited(input, weight, bias=None, stride=1, padding=0, dilation=1, groups=1):
        if torch.is_grad_enabled() and (input.requires_grad or weight.requires_grad) and input.dim() == 4:
            call = ConvCall(
                cin=int(input.shape[1]),
                kernel=(int(weight.shape[2]), int(weight.shape[3])),
                stride=_pair(stride),
                padding=str(padding),
                channels_last=not input.is_contiguous() and input.is_contiguous(memory_format=torch.channels_last),
            )
            calls.append(call)
            if on_call is not None:
                on_call(call)
        return original(input, weight, bias, stride, padding, dilation, groups)

    F.conv2d = audited
    try:
        yield calls
    finally:
        F.conv2d = original


# ---------------------------------------------------------------------------------------- cases
@dataclass(frozen=True)
class Case:
    """A trainable model at one configuration: ``kind`` mapper | pose | debit, ``config`` the keyword
    arguments of its config, ``source`` where the configuration comes from, ``train`` (debit) the
    ``perception.train.TrainConfig`` fields its loss reads."""

    name: str
    kind: str
    config: dict
    source: str
    train: dict = field(default_factory=dict)


def _shipped_config(package: str, name: str) -> dict:
    return json.loads(resources.files(package).joinpath("weights", name).read_text())["config"]


def cases() -> list[Case]:
    """Every trainable model at its shipped configuration (read from the shipped cards), at its training
    command's defaults, and at every configuration that the test suite trains."""
    debit_n = _shipped_config("perception", "debit-n.json")
    tiny = dict(
        variant="test", enc_embed_dim=32, enc_depth=2, enc_num_heads=2, dec_embed_dim=24, dec_depth=2,
        dec_num_heads=2, rpev_hidden=16, proj_dim=8,
    )  # fmt: skip
    pooled = dict(rpev_head="pooled", covis_weight=1.0, corr_weight=1.0)
    return [
        Case("mapper-shipped", "mapper", _shipped_config("mapping", "mapper.json"), "mapping/weights/mapper.json"),
        Case(
            "mapper-ans-shipped",
            "mapper",
            _shipped_config("mapping", "mapper-ans.json"),
            "mapping/weights/mapper-ans.json (the previous default)",
        ),
        Case("mapper-train-default", "mapper", {"design": "depth"}, "ans-debit train mapper (defaults)"),
        Case(
            "mapper-ans-w4",
            "mapper",
            {"design": "ans", "width": 4, "input_px": 64, "fc_dim": 16},
            "tests/test_learned_mapping.py::test_training_resumes_exactly",
        ),
        Case(
            "mapper-ans-w8",
            "mapper",
            {"design": "ans", "width": 8, "input_px": 64, "fc_dim": 64},
            "tests/test_learned_mapping.py::test_both_designs_give_patches_and_learn_a_batch",
        ),
        Case(
            "mapper-bev-w32",
            "mapper",
            {"design": "bev", "width": 32},
            "ans-debit train mapper --design bev (the shipped design)",
        ),
        Case(
            "mapper-bev-w8",
            "mapper",
            {"design": "bev", "width": 8, "input_px": 64, "fc_dim": 64},
            "tests/test_learned_mapping.py::test_both_designs_give_patches_and_learn_a_batch",
        ),
        Case(
            "mapper-depth-w8",
            "mapper",
            {"design": "depth", "width": 8, "input_px": 64, "fc_dim": 64},
            "tests/test_learned_mapping.py::test_both_designs_give_patches_and_learn_a_batch",
        ),
        Case("pose-shipped", "pose", _shipped_config("mapping", "pose-estimator.json"), "pose-estimator.json"),
        Case("pose-fc64", "pose", {"fc_dim": 64}, "tests/test_learned_mapping.py::test_pose_estimator_fits_residuals"),
        Case("debit-n-shipped", "debit", debit_n, "perception/weights/debit-n.json", pooled),
        Case("debit-p-rpev", "debit", {"variant": "debit-p"}, "tests/test_training.py (train rpev)"),
        Case("debit-p-croco", "debit", {"variant": "debit-p", "croco_head": True}, "tests/test_training.py"),
        Case(
            "debit-tiny-cosine",
            "debit",
            {**tiny, "pos_embed": "cosine", "croco_head": True, "adapter_dim": 4},
            "tests/test_perception.py::test_shapes_gradients_and_determinism",
        ),
        Case(
            "debit-tiny-rope",
            "debit",
            {**tiny, "pos_embed": "RoPE100", "croco_head": True, "adapter_dim": 4},
            "tests/test_perception.py::test_shapes_gradients_and_determinism",
        ),
        Case("debit-tiny-pooled", "debit", {**tiny, "rpev_head": "pooled"}, "tests/test_perception.py", pooled),
    ]


# --------------------------------------------------------------------------- models, batches, losses
def _random_rotations(rng, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ],
        0,
    ).transpose(2, 0, 1)


@dataclass
class Trainable:
    """A built case: ``model``; ``batch(rng, size) -> dict`` of what the data path hands the trainer (uint8
    frames, numpy-made pose inputs, labels); ``prepare(model, batch) -> dict``, the batch with the model's
    inputs added through its real input path (its own ``preprocess``); ``loss(model, prepared) -> scalar``,
    the training loss; ``optimizer()`` as its training command makes it."""

    model: object
    batch: Callable
    prepare: Callable
    loss: Callable
    optimizer: Callable

    def step_loss(self, batch: dict):
        return self.loss(self.model, self.prepare(self.model, batch))


def build(case: Case) -> Trainable:
    """The case's model (random weights from torch's current seed) with its loss, batches and optimiser."""
    builders = {"mapper": _build_mapper, "pose": _build_pose, "debit": _build_debit}
    if case.kind not in builders:
        raise ValueError(f"unknown model kind '{case.kind}'")
    return builders[case.kind](case)


def _build_mapper(case: Case) -> Trainable:
    """The learned mapper on random frames, random depth and random obstacle / explored patches."""
    import torch

    from mapping.learned import CameraSpec, LearnedMapper, LearnedMapperConfig, mapper_loss
    from mapping.projection import MapperConfig

    cfg = dict(case.config)
    cfg["camera"] = CameraSpec(**cfg.get("camera", {}))
    cfg["projection"] = MapperConfig(**cfg.get("projection", {}))
    model = LearnedMapper(LearnedMapperConfig(**cfg))
    cam = model.config.camera
    V = model.config.projection.vision_range_cells

    def batch(rng, n):
        return {
            "rgb": torch.from_numpy(rng.integers(0, 256, (n, cam.height_px, cam.width_px, 3), dtype=np.uint8)),
            "ego": torch.from_numpy((rng.random((n, 2, V, V)) < 0.3).astype(np.uint8)),
            "depth": torch.from_numpy(rng.uniform(0.3, 6.0, (n, cam.height_px, cam.width_px)).astype(np.float32)),
        }

    return Trainable(
        model,
        batch,
        lambda m, b: {**b, "x": m.preprocess(b["rgb"])},
        lambda m, p: mapper_loss(m, m(p["x"]), p)[0],
        lambda: torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4),
    )


def _build_pose(case: Case) -> Trainable:
    """The pose estimator on random map patches and sensed motions."""
    import torch

    from mapping.pose_estimator import PoseEstimator, PoseEstimatorConfig

    from .pose import inputs

    cfg = dict(case.config)
    if "target_scale" in cfg:
        cfg["target_scale"] = tuple(cfg["target_scale"])
    model = PoseEstimator(PoseEstimatorConfig(**cfg))
    V = model.config.vision_range_cells
    scale = torch.tensor(model.config.target_scale, dtype=torch.float32)

    def batch(rng, n):
        prev = (rng.random((n, 2, V, V)) < 0.3).astype(np.float32)
        cur = (rng.random((n, 2, V, V)) < 0.3).astype(np.float32)
        sensed = np.stack([rng.uniform(0, 0.25, n), rng.normal(0, 0.02, n), rng.normal(0, 0.1, n)], 1)
        target = rng.normal(0, 0.02, (n, 3)).astype(np.float32)
        return {"x": torch.from_numpy(inputs(model, prev, cur, sensed)), "y": torch.from_numpy(target) / scale}

    return Trainable(
        model,
        batch,
        lambda m, b: b,
        lambda m, p: ((m(p["x"]) - p["y"]) ** 2).mean(),
        lambda: torch.optim.Adam(model.parameters(), lr=1e-3),
    )


def _build_debit(case: Case) -> Trainable:
    """DEBiT (CroCo's masked reconstruction or the RPEV heads) on random image pairs and labels."""
    import torch

    from perception.config import DebitConfig, variant
    from perception.model import Binocular
    from perception.train import TrainConfig, croco_loss, make_optimizer, rpev_loss

    cfg = dict(case.config)
    croco = bool(cfg.get("croco_head", False))
    tc = TrainConfig(task="croco" if croco else "rpev", **case.train)
    if set(cfg) <= {"variant", "croco_head", "rpev_head"}:
        dc = variant(cfg.pop("variant"), **cfg)
    else:
        dc = DebitConfig(**cfg)
    model = Binocular(dc)
    S, P = dc.img_size, dc.patch_size
    N = (S // P) ** 2

    def batch(rng, n):
        out = {
            "obs": torch.from_numpy(rng.integers(0, 256, (n, S, S, 3), dtype=np.uint8)),
            "goal": torch.from_numpy(rng.integers(0, 256, (n, S, S, 3), dtype=np.uint8)),
            "t": torch.from_numpy(rng.normal(0, 2, (n, 3)).astype(np.float32)),
            "R": torch.from_numpy(_random_rotations(rng, n).astype(np.float32)),
            "v": torch.from_numpy(rng.random(n).astype(np.float32)),
            "covis": torch.from_numpy((rng.random((n, N)) < 0.4).astype(np.float32)),
            "corr": torch.from_numpy(np.where(rng.random((n, N)) < 0.4, rng.integers(0, N, (n, N)), -1)),
        }
        keep = np.zeros((n, N), bool)
        keep[:, : max(1, round(N * (1 - tc.mask_ratio)))] = True
        out["keep"] = torch.from_numpy(rng.permuted(keep, axis=1))
        return out

    def prepare(m, b):
        return {**b, "obs_x": Binocular.preprocess(b["obs"]), "goal_x": Binocular.preprocess(b["goal"])}

    def loss(m, b):
        obs, goal = b["obs_x"], b["goal_x"]
        if croco:
            return croco_loss(m(obs, goal, b["keep"]), obs, b["keep"], P)
        if tc.corr_weight > 0:
            m.last_cross_attention(True)
        out = m(obs, goal)
        att = m.attention_map() if tc.corr_weight > 0 else None
        covis = b["covis"] if tc.covis_weight > 0 else None
        corr = b["corr"] if tc.corr_weight > 0 else None
        total, _ = rpev_loss(
            out, b["t"], b["R"], b["v"], tc.tau, tc.rot_reg, covis, tc.covis_weight, att, corr, tc.corr_weight
        )
        return total

    return Trainable(model, batch, prepare, loss, lambda: make_optimizer(model, tc))


# ---------------------------------------------------------------------------------------- check
def _pass(t: Trainable, batch: dict, seed: int, onednn: bool) -> tuple[float, dict, list[ConvCall]]:
    import torch

    t.model.train()
    t.model.zero_grad(set_to_none=True)
    torch.manual_seed(seed)  # the same dropout masks in every pass
    with torch.backends.mkldnn.flags(enabled=onednn), conv_audit() as calls:
        loss = t.step_loss(batch)
        loss.backward()  # inside the block: the backward kernels are chosen when it runs
    grads = {n: p.grad.detach().clone() for n, p in t.model.named_parameters() if p.grad is not None}
    return float(loss.detach()), grads, calls


def _rel_errors(grads: dict, ref: dict) -> dict:
    """Per parameter: ||g - g_ref|| / max(||g_ref||, GRAD_FLOOR ||G_ref||) (module docstring)."""
    total = float(sum(float((g.double() ** 2).sum()) for g in ref.values())) ** 0.5
    floor = GRAD_FLOOR * total
    out = {}
    for name, g in ref.items():
        if name in grads and max(float(g.double().norm()), floor) > 0:
            diff = float((grads[name].double() - g.double()).norm())
            out[name] = diff / max(float(g.double().norm()), floor)
    return out


def check_case(case: Case, batch_size: int = 4, seed: int = 0) -> dict:
    """One forward-backward pass of ``case`` with oneDNN against the same pass without it (module
    docstring): the loss of both, each parameter's relative gradient error (the worst five), the
    tolerance, the convolutions called and those of the unsafe pattern, and ``ok``."""
    import torch

    torch.manual_seed(seed)
    t = build(case)
    batch = t.batch(np.random.default_rng(seed), batch_size)
    loss, grads, calls = _pass(t, batch, seed, onednn=True)
    ref_loss, ref, _ = _pass(t, batch, seed, onednn=False)
    missing = sorted(set(ref) ^ set(grads))
    errors = _rel_errors(grads, ref)
    tol = GRAD_RTOL
    worst = sorted(errors.items(), key=lambda kv: -kv[1])[:5]
    bad = [c.describe() for c in dict.fromkeys(c for c in calls if unsafe(c))]
    loss_err = abs(loss - ref_loss) / max(abs(ref_loss), 1e-12)
    ok = not bad and not missing and loss_err <= LOSS_RTOL and all(e <= tol for e in errors.values())
    return {
        "case": case.name,
        "source": case.source,
        "ok": ok,
        "loss": loss,
        "loss_reference": ref_loss,
        "max_grad_rel_error": max(errors.values(), default=0.0),
        "tolerance": tol,
        "worst": [{"parameter": n, "rel_error": e} for n, e in worst],
        "parameters_compared": len(errors),
        "parameters_without_gradient_in_one_pass": missing,
        "convolutions": len(calls),
        "unsafe_convolutions": bad,
    }


def check_in_process(names: list[str], threads: int, batch_size: int = 4, seed: int = 0) -> Iterator[dict]:
    """``check_case`` for the named cases at ``threads`` torch threads, in this process."""
    import torch

    torch.set_num_threads(threads)
    known = {c.name: c for c in cases()}
    for name in names:
        yield {**check_case(known[name], batch_size, seed), "threads": threads}


CASE_TIMEOUT_S = 300
"""A case that takes longer (oneDNN's faulty kernel can spin) is reported as hung."""


def check_isolated(
    names: list[str] | None = None,
    threads: tuple[int, ...] = (1, 2),
    batch_size: int = 4,
    seed: int = 0,
    env: dict | None = None,
    progress: bool = False,
) -> dict:
    """Every case (or those named) at each thread count, in child processes, so that a kernel that aborts,
    crashes or hangs fails its case instead of ending the check: a child that dies is replaced by a new one
    for the remaining cases. ``env`` (added to this process's environment) sets the children's kernel caps,
    e.g. ``{"ONEDNN_MAX_CPU_ISA": "AVX2"}``. Returns the children's ``cpu_path``, the tolerances, every
    case's result and ``ok``."""
    import subprocess
    import sys

    from tqdm import tqdm

    known = [c.name for c in cases()]
    unknown = [n for n in names or () if n not in known]
    if unknown:
        raise ValueError(f"unknown case '{unknown[0]}'; choose from {', '.join(known)}")
    chosen = list(names) if names else known
    child_env = {**os.environ, **(env or {})}
    results, machine = [], None
    bar = tqdm(total=len(chosen) * len(threads), desc="gradient check", unit="case", disable=not progress)
    for n_threads in threads:
        todo = list(chosen)
        while todo:
            cmd = [sys.executable, "-m", "ans_debit.training.gradcheck", "--threads", str(n_threads), "--batch-size"]
            cmd += [str(batch_size), "--seed", str(seed), *todo]
            p = subprocess.run(cmd, capture_output=True, text=True, env=child_env)
            started = None
            for line in p.stdout.splitlines():
                if line.startswith("START "):
                    started = line.split(" ", 1)[1]
                elif line.startswith("MACHINE "):
                    machine = json.loads(line.split(" ", 1)[1])
                elif line.startswith("RESULT "):
                    results.append(json.loads(line.split(" ", 1)[1]))
                    todo.remove(results[-1]["case"])
                    started = None
                    bar.update(1)
            if p.returncode == 0 and not todo:
                break
            if started is None:  # the child died before a case began: nothing to blame on a case
                raise RuntimeError(f"the gradient-check worker failed (exit {p.returncode}): {p.stderr[-2000:]}")
            hung = "Timeout" in p.stderr
            last = (p.stderr.strip().splitlines() or [""])[-1][:300]
            why = f"hung (over {CASE_TIMEOUT_S} s)" if hung else f"the process died (exit {p.returncode}): {last}"
            results.append({"case": started, "threads": n_threads, "ok": False, "crashed": why})
            todo.remove(started)
            bar.update(1)
    bar.close()
    return {
        "machine": machine,
        "tolerance": {"grad_rel": GRAD_RTOL, "grad_floor": GRAD_FLOOR, "loss_rel": LOSS_RTOL},  # fmt: skip
        "ok": all(r["ok"] for r in results),
        "cases": results,
    }


def _worker(argv: list[str]) -> int:
    """The child of ``check_isolated``: START / RESULT lines of JSON on stdout, one case after another."""
    import argparse
    import faulthandler
    import sys

    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, required=True)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("cases", nargs="+")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(a.threads)
    print("MACHINE " + json.dumps(cpu_path()), flush=True)
    for name in a.cases:
        print(f"START {name}", flush=True)
        faulthandler.dump_traceback_later(CASE_TIMEOUT_S, exit=True, file=sys.stderr)
        (res,) = check_in_process([name], a.threads, a.batch_size, a.seed)
        faulthandler.cancel_dump_traceback_later()
        print("RESULT " + json.dumps(res), flush=True)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(_worker(sys.argv[1:]))
