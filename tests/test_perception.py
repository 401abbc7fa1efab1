"""The DEBiT binocular model: sizes, shapes, gradients, position embeddings against independent references,
and CroCo parity through checkpoints written in CroCo's layout by a reference forward pass of our own."""

import argparse
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from perception.checkpoints import CheckpointError, load, parse_constructor, read, save
from perception.config import PAPER_PARAMS, VARIANTS, DebitConfig, variant
from perception.model import Binocular
from perception.pos_embed import RoPE2D, sincos_2d

torch.set_num_threads(2)


@pytest.mark.parametrize("name", list(PAPER_PARAMS))
def test_paper_variants_have_the_paper_sizes(name):
    with torch.device("meta"):
        m = Binocular(VARIANTS[name])
    n = m.parameter_groups()["binocular"]
    assert abs(n / PAPER_PARAMS[name] - 1) < 0.05, (name, n)


def tiny(**kw):
    return DebitConfig(
        variant="test",
        enc_embed_dim=32,
        enc_depth=2,
        enc_num_heads=2,
        dec_embed_dim=24,
        dec_depth=2,
        dec_num_heads=2,
        rpev_hidden=16,
        proj_dim=8,
        **kw,
    )


@pytest.mark.trains
@pytest.mark.parametrize("pos_embed", ["cosine", "RoPE100"])
def test_shapes_gradients_and_determinism(pos_embed):
    torch.manual_seed(0)
    m = Binocular(tiny(pos_embed=pos_embed, croco_head=True, adapter_dim=4))
    a, b = torch.rand(3, 3, 112, 112), torch.rand(3, 3, 112, 112)
    out = m(Binocular.preprocess(a), Binocular.preprocess(b))
    assert out.t.shape == (3, 3) and out.R.shape == (3, 3, 3) and out.v.shape == (3,)
    assert torch.allclose(torch.linalg.det(out.R), torch.ones(3), atol=1e-5)
    assert torch.allclose(out.R @ out.R.transpose(1, 2), torch.eye(3).expand(3, 3, 3), atol=1e-5)
    keep = torch.zeros(3, 49, dtype=torch.bool)
    keep[:, ::10] = True
    pred = m.croco(a, b, keep)
    assert pred.shape == (3, 49, 16 * 16 * 3)
    loss = out.t.sum() + out.v.sum() + out.R_raw.sum() + pred.sum()
    loss.backward()
    for name, p in m.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        if "adapter.down" not in name:  # the adapters' up-projection starts at zero, so down gets no gradient
            assert p.grad.abs().sum() > 0, name
    m.eval()
    with torch.no_grad():
        assert torch.equal(m(a, b).t, m(a, b).t)


def test_fresh_adapters_change_nothing():
    torch.manual_seed(1)
    base = Binocular(tiny())
    torch.manual_seed(1)
    with_ad = Binocular(tiny(adapter_dim=4))
    with_ad.load_state_dict(base.state_dict(), strict=False)
    x, y = torch.rand(2, 3, 112, 112), torch.rand(2, 3, 112, 112)
    with torch.no_grad():
        assert torch.allclose(base.binocular(x, y), with_ad.binocular(x, y), atol=1e-6)


@pytest.mark.parametrize("pos_embed", ["cosine", "RoPE100"])
def test_cached_goal_tokens_and_memory_give_the_same_representation_and_attention_map(pos_embed):
    torch.manual_seed(2)
    m = Binocular(tiny(pos_embed=pos_embed)).eval()
    x, g = torch.rand(3, 3, 112, 112), torch.rand(1, 3, 112, 112)
    m.last_cross_attention(True)
    with torch.no_grad():
        direct = m.binocular(x, g.expand(3, -1, -1, -1))
        att = m.attention_map()
        cached = m.binocular(x, m.encode(g.expand(3, -1, -1, -1)))
        memory = m.goal_memory(g)  # one goal for the batch of three observations
        remembered = m.binocular(x, memory)
        att_mem = m.attention_map()
        other = m.binocular(x, m.goal_memory(torch.rand(1, 3, 112, 112)))
    assert torch.allclose(direct, cached) and att.shape == (3, 49, 49)
    assert torch.allclose(direct, remembered, atol=1e-6) and torch.allclose(att, att_mem, atol=1e-6)
    assert not torch.allclose(direct, other, atol=1e-3)  # the memory is the goal's, not a constant
    assert len(memory.kv) == m.config.dec_depth and memory.kv[0][0].shape == (1, 2, 49, 12)
    assert torch.allclose(att.sum(-1), torch.ones(3, 49), atol=1e-5)


# --------------------------------------------------------------------- position embeddings by hand
def test_sincos_table_by_hand():
    D, rows, cols = 16, 3, 5
    t = sincos_2d(D, rows, cols)
    q = D // 4
    for r in range(rows):
        for c in range(cols):
            n = r * cols + c  # row-major tokens
            for i in range(q):
                w = 1.0 / 10000 ** (i / q)
                # columns in the first half (sin then cos), rows in the second
                assert math.isclose(t[n, i], math.sin(c * w), abs_tol=1e-6)
                assert math.isclose(t[n, q + i], math.cos(c * w), abs_tol=1e-6)
                assert math.isclose(t[n, 2 * q + i], math.sin(r * w), abs_tol=1e-6)
                assert math.isclose(t[n, 3 * q + i], math.cos(r * w), abs_tol=1e-6)


def rope_reference(x, pos, freq=100.0):
    """RoPE as complex rotations: in each half (rows, then columns) channel j and j + h/2 form a complex
    number turned by pos * freq^(-2j/h)."""
    B, H, N, d = x.shape
    out = torch.empty_like(x, dtype=torch.float64)
    h = d // 2
    for half, p in ((0, pos[..., 0]), (1, pos[..., 1])):
        seg = x[..., half * h : (half + 1) * h].double()
        z = torch.complex(seg[..., : h // 2], seg[..., h // 2 :])
        theta = p[:, None, :, None].double() * freq ** (-2.0 * torch.arange(h // 2, dtype=torch.float64) / h)
        zr = z * torch.exp(1j * theta)
        out[..., half * h : half * h + h // 2] = zr.real
        out[..., half * h + h // 2 : (half + 1) * h] = zr.imag
    return out


def test_rope_against_complex_rotations():
    torch.manual_seed(3)
    x = torch.randn(2, 3, 12, 16)
    pos = torch.randint(0, 7, (2, 12, 2))
    got = RoPE2D(100.0)(x, pos).double()
    assert torch.allclose(got, rope_reference(x, pos), atol=1e-5)
    # relative: rotating q and k by the same shift leaves q.k unchanged
    q, k = torch.randn(1, 1, 1, 16), torch.randn(1, 1, 1, 16)
    r = RoPE2D(100.0)
    dots = [
        (r(q, torch.tensor([[[a, b]]])) * r(k, torch.tensor([[[a + 1, b + 2]]]))).sum() for a, b in ((0, 0), (3, 2))
    ]
    assert torch.allclose(dots[0], dots[1], atol=1e-5)


# --------------------------------------------------------------------- CroCo parity, reference code
def _ln(x, sd, k):
    return F.layer_norm(x, x.shape[-1:], sd[k + ".weight"], sd[k + ".bias"], eps=1e-6)


def _lin(x, sd, k):
    return x @ sd[k + ".weight"].T + sd[k + ".bias"]


def _att(q, k, v, heads, qpos, kpos, rope):
    B, Nq, C = q.shape
    d = C // heads

    def split(t):
        return t.reshape(B, t.shape[1], heads, d).transpose(1, 2)

    q, k, v = split(q), split(k), split(v)
    if rope:
        q, k = rope_reference(q, qpos).float(), rope_reference(k, kpos).float()
    w = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(d), -1)
    return (w @ v).transpose(1, 2).reshape(B, Nq, C)


def reference_forward(sd, kw, img1, img2):
    """CroCo's encoder and decoder written from its description (REFERENCE.md section 5) with plain tensor
    operations on a state dict: returns (encoder tokens of img1, of img2, decoder tokens)."""
    rope = kw["pos_embed"].startswith("RoPE")
    p = 16
    n = img1.shape[-1] // p
    pos = torch.tensor([[r, c] for r in range(n) for c in range(n)])[None].expand(img1.shape[0], -1, -1)

    def encode(img):
        x = (
            F.conv2d(img, sd["patch_embed.proj.weight"], sd["patch_embed.proj.bias"], stride=p)
            .flatten(2)
            .transpose(1, 2)
        )
        if not rope:
            x = x + torch.from_numpy(_table(kw["enc_embed_dim"], n))
        for i in range(kw["enc_depth"]):
            b = f"enc_blocks.{i}."
            h = _ln(x, sd, b + "norm1")
            q, k, v = _lin(h, sd, b + "attn.qkv").chunk(3, -1)
            x = x + _lin(_att(q, k, v, kw["enc_num_heads"], pos, pos, rope), sd, b + "attn.proj")
            h = _ln(x, sd, b + "norm2")
            x = x + _lin(F.gelu(_lin(h, sd, b + "mlp.fc1")), sd, b + "mlp.fc2")
        return _ln(x, sd, "enc_norm")

    e1, e2 = encode(img1), encode(img2)
    x, y = _lin(e1, sd, "decoder_embed"), _lin(e2, sd, "decoder_embed")
    if not rope:
        t = torch.from_numpy(_table(kw["dec_embed_dim"], n))
        x, y = x + t, y + t
    for i in range(kw["dec_depth"]):
        b = f"dec_blocks.{i}."
        h = _ln(x, sd, b + "norm1")
        q, k, v = _lin(h, sd, b + "attn.qkv").chunk(3, -1)
        x = x + _lin(_att(q, k, v, kw["dec_num_heads"], pos, pos, rope), sd, b + "attn.proj")
        yn = _ln(y, sd, b + "norm_y")
        h = _ln(x, sd, b + "norm2")
        a = _att(
            _lin(h, sd, b + "cross_attn.projq"),
            _lin(yn, sd, b + "cross_attn.projk"),
            _lin(yn, sd, b + "cross_attn.projv"),
            kw["dec_num_heads"],
            pos,
            pos,
            rope,
        )
        x = x + _lin(a, sd, b + "cross_attn.proj")
        h = _ln(x, sd, b + "norm3")
        x = x + _lin(F.gelu(_lin(h, sd, b + "mlp.fc1")), sd, b + "mlp.fc2")
    return e1, e2, _ln(x, sd, "dec_norm")


def _table(D, n):
    """MAE-style 2-D sin-cos, written independently: column first, then row."""
    out = np.zeros((n * n, D), np.float32)
    q = D // 4
    for r in range(n):
        for c in range(n):
            for i in range(q):
                w = 1.0 / 10000 ** (i / q)
                out[r * n + c, [i, q + i, 2 * q + i, 3 * q + i]] = [
                    math.sin(c * w),
                    math.cos(c * w),
                    math.sin(r * w),
                    math.cos(r * w),
                ]
    return out


def croco_state(kw, seed=0):
    """A random state dict in CroCo's layout (names and shapes of CroCoNet's parameters)."""
    g = torch.Generator().manual_seed(seed)
    E, D, hid_e, hid_d = kw["enc_embed_dim"], kw["dec_embed_dim"], 4 * kw["enc_embed_dim"], 4 * kw["dec_embed_dim"]

    def r(*s, scale=0.2):
        return torch.randn(*s, generator=g) * scale

    sd = {"patch_embed.proj.weight": r(E, 3, 16, 16, scale=0.05), "patch_embed.proj.bias": r(E)}
    for i in range(kw["enc_depth"]):
        b = f"enc_blocks.{i}."
        sd.update(
            {
                b + "norm1.weight": 1 + r(E),
                b + "norm1.bias": r(E),
                b + "attn.qkv.weight": r(3 * E, E),
                b + "attn.qkv.bias": r(3 * E),
                b + "attn.proj.weight": r(E, E),
                b + "attn.proj.bias": r(E),
                b + "norm2.weight": 1 + r(E),
                b + "norm2.bias": r(E),
                b + "mlp.fc1.weight": r(hid_e, E),
                b + "mlp.fc1.bias": r(hid_e),
                b + "mlp.fc2.weight": r(E, hid_e),
                b + "mlp.fc2.bias": r(E),
            }
        )
    sd.update(
        {
            "enc_norm.weight": 1 + r(E),
            "enc_norm.bias": r(E),
            "mask_token": r(1, 1, D),
            "decoder_embed.weight": r(D, E),
            "decoder_embed.bias": r(D),
        }
    )
    for i in range(kw["dec_depth"]):
        b = f"dec_blocks.{i}."
        for n in ("norm1", "norm2", "norm3", "norm_y"):
            sd.update({b + n + ".weight": 1 + r(D), b + n + ".bias": r(D)})
        sd.update(
            {
                b + "attn.qkv.weight": r(3 * D, D),
                b + "attn.qkv.bias": r(3 * D),
                b + "attn.proj.weight": r(D, D),
                b + "attn.proj.bias": r(D),
            }
        )
        for n in ("projq", "projk", "projv", "proj"):
            sd.update({b + f"cross_attn.{n}.weight": r(D, D), b + f"cross_attn.{n}.bias": r(D)})
        sd.update(
            {
                b + "mlp.fc1.weight": r(hid_d, D),
                b + "mlp.fc1.bias": r(hid_d),
                b + "mlp.fc2.weight": r(D, hid_d),
                b + "mlp.fc2.bias": r(D),
            }
        )
    sd.update(
        {
            "dec_norm.weight": 1 + r(D),
            "dec_norm.bias": r(D),
            "prediction_head.weight": r(768, D),
            "prediction_head.bias": r(768),
        }
    )
    if not kw["pos_embed"].startswith("RoPE"):  # CroCo stores its cosine tables (here for a 224 px grid)
        sd["enc_pos_embed"] = torch.from_numpy(_table(E, 14))
        sd["dec_pos_embed"] = torch.from_numpy(_table(D, 14))
    return sd


KW = dict(enc_embed_dim=48, enc_depth=2, enc_num_heads=3, dec_embed_dim=32, dec_depth=2, dec_num_heads=2)


def rel(a, b):
    return float((a - b).norm() / b.norm())


@pytest.mark.parametrize("form", ["croco_kwargs", "args.model", "v1-defaults"])
@pytest.mark.parametrize("pos_embed", ["cosine", "RoPE100"])
def test_croco_checkpoints_load_and_match_the_reference_forward(tmp_path, form, pos_embed):
    kw = {**KW, "pos_embed": pos_embed}
    if form == "v1-defaults":
        if pos_embed != "cosine":
            pytest.skip("the v1 release is cosine only")
        kw = dict(
            enc_embed_dim=768,
            enc_depth=12,
            enc_num_heads=12,
            dec_embed_dim=512,
            dec_depth=8,
            dec_num_heads=16,
            pos_embed="cosine",
        )
    sd = croco_state(kw)
    if form == "croco_kwargs":
        ckpt = {"model": sd, "croco_kwargs": {**kw, "img_size": 224, "mask_ratio": 0.9}}
    elif form == "args.model":
        args = ", ".join(f"{k}={v!r}" for k, v in kw.items())
        ckpt = {"model": sd, "args": argparse.Namespace(model=f"CroCoNet({args})", lr=1e-4)}
    else:
        ckpt = {"model": sd}
    path = tmp_path / "croco.pth"
    torch.save(ckpt, path)
    m = load(path).eval()
    assert m.config.croco_head and m.config.pos_embed == pos_embed and m.checkpoint_format == "croco"
    torch.manual_seed(5)
    a, b = torch.rand(2, 3, 112, 112), torch.rand(2, 3, 112, 112)
    with torch.no_grad():
        e1, e2, dec = reference_forward(sd, kw, a, b)
        t1, t2 = m.encode(a), m.encode(b)
        d = m.decode(t1, t2)
    assert rel(t1.x, e1) < 1e-4 and rel(t2.x, e2) < 1e-4 and rel(d, dec) < 1e-4


def test_a_debit_release_checkpoint_loads_under_its_prefix(tmp_path):
    cfg = variant("debit-p")
    src = Binocular(cfg)
    sd = {
        f"actor_critic.net.binocular_encoder.{k}": v
        for k, v in src.state_dict().items()
        if not k.startswith("rpev_head.")
    }
    sd["actor_critic.net.state_encoder.rnn.weight_ih_l0"] = torch.zeros(3, 3)  # the rest of the agent
    torch.save({"state_dict": sd, "config": {"anything": 1}}, tmp_path / "debit.pth")
    m = load(tmp_path / "debit.pth").eval()
    assert m.config.variant == "debit-p" and m.checkpoint_format == "debit"
    x, g = torch.rand(1, 3, 112, 112), torch.rand(1, 3, 112, 112)
    with torch.no_grad():
        assert torch.allclose(m.binocular(x, g), src.eval().binocular(x, g), atol=1e-6)


def test_our_checkpoints_round_trip(tmp_path):
    torch.manual_seed(4)
    m = Binocular(tiny(pos_embed="RoPE100", adapter_dim=4)).eval()
    side = save(m, tmp_path / "m.safetensors", {"seed": 3})
    back = load(tmp_path / "m.safetensors").eval()
    assert back.config == m.config and side.read_text().count('"seed": 3') == 1
    x, g = torch.rand(1, 3, 112, 112), torch.rand(1, 3, 112, 112)
    with torch.no_grad():
        assert torch.equal(back(x, g).t, m(x, g).t)


def test_the_rpev_head_still_sees_its_input_when_every_projected_feature_is_negative():
    """The collapse we trained into: RPEV training drove all of g's outputs below zero, a bare ReLU then
    passed nothing and t, R, v became constants. The head's LayerNorm keeps them input-dependent."""
    from perception.model import RPEVHead

    torch.manual_seed(0)
    head = RPEVHead(64, 32).eval()
    rep = -(torch.rand(8, 64) + 0.1)  # every feature negative, different per sample
    with torch.no_grad():
        out = head(rep)
    assert (rep < 0).all()
    assert out.v.std() > 1e-3 and out.t.std(0).min() > 1e-3


def test_float16_checkpoints_load_into_float32_models(tmp_path):
    torch.manual_seed(1)
    m = Binocular(tiny()).eval()
    save(m, tmp_path / "h.safetensors", dtype=torch.float16)
    from safetensors.torch import load_file

    assert {v.dtype for v in load_file(str(tmp_path / "h.safetensors")).values()} == {torch.float16}
    back = load(tmp_path / "h.safetensors").eval()
    assert next(back.parameters()).dtype == torch.float32
    x, g = torch.rand(2, 3, 112, 112), torch.rand(2, 3, 112, 112)
    with torch.no_grad():
        a, b = m(x, g), back(x, g)
    assert torch.allclose(a.v, b.v, atol=2e-2) and not torch.equal(a.v, b.v)  # rounded, not lost


def test_a_training_run_directory_names_its_model(tmp_path):
    m = Binocular(tiny()).eval()
    save(m, tmp_path / "run" / "model.safetensors") if (tmp_path / "run").mkdir() is None else None
    back = load(tmp_path / "run")
    assert back.config == m.config
    with pytest.raises(CheckpointError, match="directory without model.safetensors"):
        load(tmp_path)


def _first_param(m):
    return next(iter(m.state_dict().values())).clone()


@pytest.mark.parametrize(
    "damage,msg",
    [
        (lambda sd: sd.pop("enc_norm.weight"), "missing key 'enc_norm.weight'"),
        (lambda sd: sd.update({"enc_blocks.9.norm1.weight": torch.ones(48)}), "unexpected key 'enc_blocks.9"),
        (lambda sd: sd.update({"decoder_embed.weight": torch.ones(32, 40)}), "has shape (32, 40)"),
        (lambda sd: sd.update({"enc_norm.bias": [0.0] * 48}), "is a list, not a tensor"),
    ],
)
def test_a_checkpoint_that_does_not_fit_is_refused_whole(tmp_path, damage, msg):
    kw = {**KW, "pos_embed": "cosine"}
    sd = croco_state(kw)
    damage(sd)
    path = tmp_path / "bad.pth"
    torch.save({"model": sd, "croco_kwargs": kw}, path)
    with pytest.raises(CheckpointError, match=msg.replace("(", r"\(").replace(")", r"\)")) as e:
        load(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_other_bad_checkpoints(tmp_path):
    good = Binocular(variant("debit-p"))
    save(good, tmp_path / "p.safetensors")
    raw = (tmp_path / "p.safetensors").read_bytes()
    (tmp_path / "cut.safetensors").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "cut.json").write_text((tmp_path / "p.json").read_text())
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load(tmp_path / "cut.safetensors")
    (tmp_path / "lonely.safetensors").write_bytes(raw)
    with pytest.raises(CheckpointError, match="its config 'lonely.json' is missing"):
        load(tmp_path / "lonely.safetensors")
    with pytest.raises(CheckpointError, match="is a debit-p model .* not the requested debit-t"):
        load(tmp_path / "p.safetensors", variant("debit-t"))
    torch.save({"model": {"x": torch.zeros(1)}}, tmp_path / "t.pth")
    (tmp_path / "trunc.pth").write_bytes((tmp_path / "t.pth").read_bytes()[:40])
    with pytest.raises(CheckpointError, match="not a readable torch file"):
        load(tmp_path / "trunc.pth")

    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    torch.save({"model": {}, "extra": Evil()}, tmp_path / "evil.pth")
    with pytest.raises(CheckpointError, match="needs unpickling objects other than tensors"):
        load(tmp_path / "evil.pth")
    with pytest.raises(CheckpointError, match="does not exist"):
        read(tmp_path / "none.pth")
    torch.save([1, 2], tmp_path / "list.pth")
    with pytest.raises(CheckpointError, match="holds a list"):
        read(tmp_path / "list.pth")


def test_constructor_strings_are_parsed_not_evaluated():
    assert parse_constructor("CroCoNet(enc_embed_dim=1024, enc_num_heads=16, pos_embed='RoPE100')") == {
        "enc_embed_dim": 1024,
        "enc_num_heads": 16,
        "pos_embed": "RoPE100",
    }
    for bad in (
        "CroCoNet(norm_layer=partial(nn.LayerNorm))",
        "__import__('os').system('x')",
        "CroCoNet(**kw)",
        "CroCoNet(1)",
        "not python (",
    ):
        with pytest.raises(CheckpointError):
            parse_constructor(bad)


def test_features_and_predict_commands_match_the_reference(tmp_path, capsys):
    import json

    import cv2

    from ans_debit.cli import main

    kw = {**KW, "pos_embed": "RoPE100"}
    sd = croco_state(kw, seed=7)
    torch.save({"model": sd, "croco_kwargs": kw}, tmp_path / "c.pth")
    rng = np.random.default_rng(0)
    a, b = (rng.integers(0, 256, (112, 112, 3), dtype=np.uint8) for _ in range(2))
    cv2.imwrite(str(tmp_path / "a.png"), cv2.cvtColor(a, cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(tmp_path / "b.png"), cv2.cvtColor(b, cv2.COLOR_RGB2BGR))
    assert (
        main(
            [
                "perception",
                "features",
                "--checkpoint",
                str(tmp_path / "c.pth"),
                "--obs",
                str(tmp_path / "a.png"),
                "--goal",
                str(tmp_path / "b.png"),
                "--out",
                str(tmp_path / "f.npz"),
            ]
        )
        == 0
    )
    capsys.readouterr()
    f = np.load(tmp_path / "f.npz")
    norm = [
        torch.from_numpy(
            (x.astype(np.float32) / 255 - np.array([0.485, 0.456, 0.406], np.float32))
            / np.array([0.229, 0.224, 0.225], np.float32)
        ).permute(2, 0, 1)[None]
        for x in (a, b)
    ]
    e1, e2, dec = reference_forward(sd, kw, *norm)
    assert rel(torch.from_numpy(f["enc_obs"]), e1[0]) < 1e-4 and rel(torch.from_numpy(f["dec"]), dec[0]) < 1e-4
    assert rel(torch.from_numpy(f["enc_goal"]), e2[0]) < 1e-4
    m = Binocular(tiny())
    save(m, tmp_path / "m.safetensors")
    assert (
        main(
            [
                "perception",
                "predict",
                "--checkpoint",
                str(tmp_path / "m.safetensors"),
                "--obs",
                str(tmp_path / "a.png"),
                "--goal",
                str(tmp_path / "b.png"),
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    R = np.array(out["R"])
    assert len(out["t"]) == 3 and np.allclose(R @ R.T, np.eye(3), atol=1e-5) and isinstance(out["v"], float)
    assert (
        main(
            [
                "perception",
                "predict",
                "--checkpoint",
                str(tmp_path / "m.safetensors"),
                "--obs",
                str(tmp_path / "none.png"),
                "--goal",
                str(tmp_path / "b.png"),
            ]
        )
        == 2
    )
    assert "cannot read the image" in capsys.readouterr().err
    assert main(["perception", "describe", "--variant", "debit-s", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert abs(d["params_binocular"] / 24e6 - 1) < 0.05 and d["params_total"] > d["params_binocular"]
    assert main(["perception", "describe", "--variant", "debit-x"]) == 2


def test_the_pooled_head_reads_each_patch_alone_for_co_visibility_and_round_trips(tmp_path):
    from perception.model import PooledRPEVHead

    torch.manual_seed(0)
    head = PooledRPEVHead(num_patches=5, proj_dim=8, hidden=16, width=12).eval()
    rep = torch.randn(3, 5 * 8)
    with torch.no_grad():
        out = head(rep)
        moved = rep.clone()
        moved[:, 2 * 8 : 3 * 8] += torch.randn(3, 8)  # patch 2's features only
        out2 = head(moved)
    assert out.covis.shape == (3, 5) and out.v.shape == (3,) and out.t.shape == (3, 3)
    changed = (out2.covis - out.covis).abs().amax(0) > 1e-6
    assert changed.tolist() == [False, False, True, False, False]
    assert (out2.v - out.v).abs().max() > 1e-6  # the pooled outputs see every patch
    assert torch.allclose(out.R, torch.eye(3).expand(3, 3, 3), atol=0.1)  # starts near the identity
    # a pooled model saves, names its head in the config, and loads back to the same outputs
    m = Binocular(tiny(rpev_head="pooled")).eval()
    save(m, tmp_path / "p.safetensors")
    back = load(tmp_path / "p.safetensors").eval()
    assert back.config.rpev_head == "pooled" and isinstance(back.rpev_head, PooledRPEVHead)
    x, g = torch.rand(2, 3, 112, 112), torch.rand(2, 3, 112, 112)
    with torch.no_grad():
        assert torch.equal(back(x, g).covis, m(x, g).covis)
    # a flat checkpoint gets a fresh pooled head on request; without the request its keys do not fit
    save(Binocular(tiny()), tmp_path / "f.safetensors")
    assert load(tmp_path / "f.safetensors", fresh=("rpev_head.",), rpev_head="pooled").config.rpev_head == "pooled"
    with pytest.raises(CheckpointError, match="rpev_head"):
        load(tmp_path / "f.safetensors", rpev_head="pooled")
    with pytest.raises(ValueError, match="neither flat nor pooled"):
        tiny(rpev_head="wide").check()


@pytest.mark.trains
@pytest.mark.parametrize("head", ["flat", "pooled"])
def test_in_batch_pair_reuse_equals_encoding_every_pair(head):
    """rpev_pairs encodes each view once; against the plain per-pair model on the same pairs: the same
    outputs and the same gradients."""
    torch.manual_seed(0)
    m = Binocular(tiny(rpev_head=head)).train()
    views = Binocular.preprocess(torch.randint(0, 256, (4, 112, 112, 3), dtype=torch.uint8))
    a, b = (torch.tensor(x) for x in zip(*[(i, j) for i in range(4) for j in range(4) if i != j]))
    fast = m.rpev_pairs(views, a, b)
    loss_fast = fast.t.sum() + fast.v.sum() + fast.R_raw.square().sum()
    grads_fast = torch.autograd.grad(loss_fast, list(m.parameters()), allow_unused=True)
    plain = m.rpev(views[a], views[b])
    loss_plain = plain.t.sum() + plain.v.sum() + plain.R_raw.square().sum()
    grads_plain = torch.autograd.grad(loss_plain, list(m.parameters()), allow_unused=True)
    assert fast.t.shape == (12, 3) and torch.allclose(fast.t, plain.t, atol=1e-5)
    assert torch.allclose(fast.v, plain.v, atol=1e-5) and torch.allclose(fast.R, plain.R, atol=1e-5)
    if head == "pooled":
        assert torch.allclose(fast.covis, plain.covis, atol=1e-5)
    for (name, _), gf, gp in zip(m.named_parameters(), grads_fast, grads_plain):
        assert (gf is None) == (gp is None), name
        if gf is not None:
            assert torch.allclose(gf, gp, rtol=1e-4, atol=1e-6), name


def test_a_conv_stem_gives_the_same_tokens_interface_and_round_trips_through_a_checkpoint(tmp_path):
    from perception.blocks import ConvPatchEmbed
    from perception.checkpoints import load, save

    stem = ConvPatchEmbed(112, 16, 64)
    convs = [m for m in stem.stem if isinstance(m, torch.nn.Conv2d)]
    # four 3 x 3 stride-2 convolutions (112 -> 56 -> 28 -> 14 -> 7), widths doubling up to the token width
    assert [(c.in_channels, c.out_channels, c.kernel_size, c.stride) for c in convs] == [
        (3, 8, (3, 3), (2, 2)),
        (8, 16, (3, 3), (2, 2)),
        (16, 32, (3, 3), (2, 2)),
        (32, 64, (3, 3), (2, 2)),
    ]
    x, pos = stem(torch.randn(2, 3, 112, 112))
    assert x.shape == (2, 49, 64) and pos.shape == (2, 49, 2) and pos[0, 8].tolist() == [1, 1]
    # a token depends on its own 16 x 16 patch's neighbourhood only (receptive field 31 px, not the image)
    img = torch.randn(1, 3, 112, 112)
    far = img.clone()
    far[..., 80:, 80:] = 0.0
    a, b = stem(img)[0], stem(far)[0]
    assert torch.equal(a[0, 0], b[0, 0]) and not torch.equal(a[0, 48], b[0, 48])
    torch.manual_seed(0)
    m = Binocular(variant("debit-p", patch_embed="conv", rpev_head="pooled")).eval()
    save(m, tmp_path / "c.safetensors", {})
    back = load(tmp_path / "c.safetensors").eval()
    assert back.config.patch_embed == "conv"
    o, g = torch.randn(2, 3, 112, 112), torch.randn(2, 3, 112, 112)
    with torch.no_grad():
        assert torch.equal(m.rpev(o, g).v, back.rpev(o, g).v)
    with pytest.raises(ValueError, match="power-of-2 patch_size"):
        variant("debit-p", patch_embed="conv", patch_size=14, img_size=112)
    with pytest.raises(ValueError, match="neither linear nor conv"):
        variant("debit-p", patch_embed="cnn")


def test_special_procrustes_without_gradients_is_the_nearest_rotation():
    """The inference path (an SVD in float64) against roma's differentiable one, and against the definition:
    a rotation (R^T R = I, det +1) no farther from M than any of 2,000 random rotations."""
    import roma
    import torch

    from perception.model import special_procrustes

    g = torch.Generator().manual_seed(0)
    M = torch.randn(64, 3, 3, generator=g)
    M[:8] *= -1  # some with det < 0: the nearest rotation is not the orthogonal polar factor
    with torch.no_grad():
        R = special_procrustes(M)
    assert torch.allclose(R, roma.special_procrustes(M), atol=1e-5)
    eye = torch.eye(3).expand(64, 3, 3)
    assert torch.allclose(R.transpose(1, 2) @ R, eye, atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(64), atol=1e-5)
    torch.manual_seed(1)
    others = roma.random_rotmat(2000)
    best = (R - M).flatten(1).norm(dim=1)
    for k in range(8):
        assert best[k] <= (others - M[k]).flatten(1).norm(dim=1).min() + 1e-5
    Mg = M.clone().requires_grad_(True)  # with gradients: roma's, differentiable
    Rg = special_procrustes(Mg)
    Rg.sum().backward()
    assert Mg.grad is not None and torch.allclose(Rg.detach(), R, atol=1e-5)
