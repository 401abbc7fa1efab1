"""The depth-free mapper (mapping.learned, its trainer, checkpoints and metrics) and pose correction."""

import json
import math

import numpy as np
import pytest
import torch

from ans_debit.training.mapper import MapperTrainConfig, train
from ans_debit.training.mapper_data import MapperDataConfig, frame_metrics
from mapping.checkpoints import load_mapper, save_mapper
from mapping.frames import GridSpec, Pose2D
from mapping.global_map import GlobalMap, MapConfig
from mapping.learned import LearnedMapper, LearnedMapperConfig, mapper_loss
from mapping.pose_correction import CorrectedPose, CorrectionConfig, compose, match, relative_motion
from mapping.projection import EgoMap
from perception.checkpoints import CheckpointError


# ------------------------------------------------------------------------------------------ metrics
def _naive(pred, true):
    """Per-frame IoU and F1 written out cell by cell."""
    out = {}
    for name in ("obstacle", "explored", "free"):
        ious, f1s = [], []
        for p, t in zip(pred, true):
            inter = union = np_ = nt = 0
            for i in range(p.shape[1]):
                for j in range(p.shape[2]):
                    if name == "obstacle":
                        a, b = p[0, i, j] == 1, t[0, i, j] == 1
                    elif name == "explored":
                        a, b = p[1, i, j] == 1, t[1, i, j] == 1
                    else:
                        a, b = p[1, i, j] == 1 and p[0, i, j] == 0, t[1, i, j] == 1 and t[0, i, j] == 0
                    inter += a and b
                    union += a or b
                    np_ += a
                    nt += b
            if union:
                ious.append(inter / union)
                f1s.append(2 * inter / (np_ + nt))
        out[f"{name}_iou"], out[f"{name}_f1"] = np.mean(ious), np.mean(f1s)
    return out


def test_frame_metrics_against_a_cell_by_cell_count():
    rng = np.random.default_rng(0)
    pred = (rng.random((5, 2, 9, 9)) < 0.3).astype(np.uint8)
    true = (rng.random((5, 2, 9, 9)) < 0.4).astype(np.uint8)
    true[2] = 0
    pred[2] = 0  # an empty frame: left out, not counted as 0 or 1
    got, ref = frame_metrics(pred, true), _naive(pred, true)
    for k, v in ref.items():
        assert got[k] == pytest.approx(v, abs=1e-12), k
    assert got["miou"] == pytest.approx((ref["free_iou"] + ref["obstacle_iou"]) / 2)
    assert got["frames"] == 5
    same = frame_metrics(true, true)
    assert same["obstacle_iou"] == same["explored_f1"] == 1.0
    assert frame_metrics(1 - true[:2], true[:2])["explored_iou"] == 0.0


# ------------------------------------------------------------------------------------------ models
@pytest.mark.trains
@pytest.mark.parametrize("design", ["ans", "depth", "bev"])
def test_both_designs_give_patches_and_learn_a_batch(design):
    torch.manual_seed(0)
    cfg = LearnedMapperConfig(design=design, width=8, input_px=64, fc_dim=64)
    m = LearnedMapper(cfg)
    rgb = torch.randint(0, 256, (4, 112, 112, 3), dtype=torch.uint8)
    depth = 0.5 + 3 * torch.rand(4, 112, 112)
    ego = torch.zeros(4, 2, 64, 64, dtype=torch.uint8)  # a learnable target: the same wall and fan in every frame
    ego[:, 0, 20:23, 10:50] = 1
    ego[:, 1, 20:, 8:56] = 1
    batch = {"rgb": rgb, "depth": depth, "ego": ego}
    opt = torch.optim.Adam(m.parameters(), 3e-3)
    losses = []
    for _ in range(25):
        m.train()
        loss, _ = mapper_loss(m, m(m.preprocess(rgb)), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.8 * losses[0]
    out = m.eval().predict(rgb.numpy())
    assert len(out) == 4 and all(isinstance(e, EgoMap) for e in out)
    assert out[0].obstacle.shape == (64, 64) and set(np.unique(out[0].explored)) <= {0.0, 1.0}
    one = m.predict(rgb.numpy()[0])
    assert np.array_equal(one.obstacle, out[0].obstacle)


def test_depth_design_projects_its_depth_like_the_sensor():
    from mapping.projection import project_depth

    m = LearnedMapper(LearnedMapperConfig(design="depth", width=8, input_px=64)).eval()
    rgb = np.random.default_rng(1).integers(0, 256, (2, 112, 112, 3), dtype=np.uint8)
    with torch.no_grad():
        d = m.depth_from_output(m(m.preprocess(torch.from_numpy(rgb)))).numpy()
    got = m.predict(rgb)
    for e, dd in zip(got, d):
        ref = project_depth(dd, 90.0, 1.25)
        assert np.array_equal(e.obstacle, ref.obstacle) and np.array_equal(e.explored, ref.explored)


@pytest.mark.parametrize("pitch_deg", [0.0, -20.0, 15.0])
def test_bev_grid_looks_up_the_pixel_whose_ray_meets_the_cell(pitch_deg):
    """Each cell's lookup point, turned back into a pixel ray (mapping.frames' conventions), meets the plane
    of its height at the cell's centre; cells outside the view are flagged."""
    from mapping.frames import camera_to_world, pixel_rays
    from mapping.learned import BEV_HEIGHTS_M, CameraSpec, bev_sampling_grid

    cam = CameraSpec(width_px=112, height_px=84, hfov_deg=79.0, height_m=1.25, pitch_deg=pitch_deg)
    cfg = LearnedMapperConfig(design="bev", camera=cam)
    g = bev_sampling_grid(cfg).numpy().reshape(64, 64, len(BEV_HEIGHTS_M), 2)
    T = camera_to_world(0.0, 0.0, 0.0, cam.height_m, np.radians(pitch_deg))  # yaw 0: forward is -Z, right +X
    f_px = (cam.width_px / 2) / np.tan(np.radians(cam.hfov_deg) / 2)
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(400):
        row, col, k = rng.integers(0, 64), rng.integers(0, 64), rng.integers(0, len(BEV_HEIGHTS_M))
        fwd, right = (63 - row + 0.5) * 0.05, (col - 32 + 0.5) * 0.05
        x, y = g[row, col, k]
        # the same cell seen through the reference pinhole: its world point in camera coordinates
        p = np.linalg.inv(T) @ np.array([right, BEV_HEIGHTS_M[k], -fwd, 1.0])
        inside = (
            p[2] > 0.05 and abs(p[0] / p[2] * f_px) <= cam.width_px / 2 and abs(p[1] / p[2] * f_px) <= cam.height_px / 2
        )
        assert (x >= -1) == inside, (row, col, k)
        if not inside:
            continue
        u, v = (x + 1) / 2 * cam.width_px, (y + 1) / 2 * cam.height_px  # continuous pixel coordinates
        ray = np.array([(u - cam.width_px / 2) / f_px, (v - cam.height_px / 2) / f_px, 1.0])
        d = T[:3, :3] @ ray
        t = (BEV_HEIGHTS_M[k] - T[1, 3]) / d[1] if abs(d[1]) > 1e-9 else np.inf
        if not np.isfinite(t):  # a ray level with the plane (the camera's own height): compare directions
            continue
        hit = T[:3, 3] + t * d
        assert hit[0] == pytest.approx(right, abs=1e-4) and hit[2] == pytest.approx(-fwd, abs=1e-4)
        checked += 1
    assert checked > 100
    assert pixel_rays(4, 4, 90.0).shape == (16, 3)  # the conventions this test leans on


def test_patch_loss_against_a_hand_count():
    from mapping.learned import patch_loss

    logits = torch.tensor([[[[2.0, -1.0]], [[0.5, 0.0]]]])  # (1, 2, 1, 2): obstacle row, explored row
    target = torch.tensor([[[[1, 0]], [[1, 1]]]])
    p = torch.sigmoid(logits)
    q = p.numpy().astype(np.float64)
    ce = [-np.log(q[0, 0, 0, 0]), -np.log(1 - q[0, 0, 0, 1]), -np.log(q[0, 1, 0, 0]), -np.log(q[0, 1, 0, 1])]
    ce = [float(c) for c in ce]
    assert float(patch_loss(logits, target)) == pytest.approx(sum(ce) / 4, rel=1e-6)
    # the obstacle channel's positive cell (only the first) counts 5 times
    assert float(patch_loss(logits, target, obstacle_weight=5.0)) == pytest.approx(
        (5 * ce[0] + sum(ce[1:])) / 4, rel=1e-6
    )
    pt = [float(p[0, 0, 0, 0]), 1 - float(p[0, 0, 0, 1]), float(p[0, 1, 0, 0]), float(p[0, 1, 0, 1])]
    focal = sum((1 - q) ** 2 * c for q, c in zip(pt, ce)) / 4
    assert float(patch_loss(logits, target, "focal")) == pytest.approx(focal, rel=1e-6)
    with pytest.raises(ValueError, match="bce, focal"):
        patch_loss(logits, target, "dice")


def test_a_second_label_joins_the_obstacle_channel_only():
    """(first + a * second) / (1 + a) on the obstacle channel, the first label alone on explored, the value
    the mean of the two channels; a = 0 is the one-label loss."""
    m = LearnedMapper(LearnedMapperConfig(design="bev", width=8, input_px=64))
    logits = torch.tensor([[[[2.0, -1.0]], [[0.5, 0.0]]]])  # (1, 2, 1, 2)
    first = torch.tensor([[[[1, 0]], [[1, 1]]]])
    second = torch.tensor([[[[0, 0]], [[0, 1]]]])
    q = torch.sigmoid(logits).numpy().astype(np.float64)[0, :, 0]

    def ce(t, c):  # mean binary cross-entropy of channel c, by hand
        return float(np.mean([-np.log(q[c, j]) if t[0, c, 0, j] else -np.log(1 - q[c, j]) for j in range(2)]))

    batch = {"ego": first, "ego_aux": second}
    value, parts = mapper_loss(m, logits, batch, aux_weight=3.0)
    want = ((ce(first, 0) + 3.0 * ce(second, 0)) / 4.0 + ce(first, 1)) / 2
    assert float(value) == pytest.approx(want, rel=1e-6)
    assert parts["aux_obstacle"] == pytest.approx(ce(second, 0), rel=1e-6)
    one, _ = mapper_loss(m, logits, {"ego": first})
    assert float(mapper_loss(m, logits, batch, aux_weight=0.0)[0]) == pytest.approx(float(one), rel=1e-7)


def test_config_errors():
    with pytest.raises(ValueError, match="unknown mapper design"):
        LearnedMapperConfig(design="lidar").check()
    with pytest.raises(ValueError, match="multiple of 32"):
        LearnedMapperConfig(input_px=100).check()


# ------------------------------------------------------------------------------------- checkpoints
def test_checkpoint_round_trip_and_clear_errors(tmp_path):
    m = LearnedMapper(LearnedMapperConfig(design="ans", width=8, input_px=64, fc_dim=32)).eval()
    path = tmp_path / "m.safetensors"
    save_mapper(m, path, {"note": 1})
    back = load_mapper(path)
    x = torch.randint(0, 256, (2, 112, 112, 3), dtype=torch.uint8)
    with torch.no_grad():
        assert torch.equal(m(m.preprocess(x)), back(back.preprocess(x)))
    assert back.config == m.config
    # another model's config: a DEBiT checkpoint's JSON
    side = json.loads(path.with_suffix(".json").read_text())
    bad = tmp_path / "debit.safetensors"
    bad.write_bytes(path.read_bytes())
    bad.with_suffix(".json").write_text(json.dumps({"config": {"patch_size": 16, "variant": "debit-n"}}))
    with pytest.raises(CheckpointError, match="holds a debit model, not a mapper"):
        load_mapper(bad)
    # wrong shapes: the JSON says width 16, the tensors are width 8
    wide = tmp_path / "wide.safetensors"
    wide.write_bytes(path.read_bytes())
    wide.with_suffix(".json").write_text(json.dumps({**side, "config": {**side["config"], "width": 16}}))
    with pytest.raises(CheckpointError, match=r"wide.safetensors': tensor '.*' has shape"):
        load_mapper(wide)
    # truncated
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(path.read_bytes()[:5000])
    cut.with_suffix(".json").write_text(path.with_suffix(".json").read_text())
    with pytest.raises(CheckpointError, match="cut.safetensors' is not a readable safetensors file"):
        load_mapper(cut)
    # an unknown config field, a missing JSON, a missing file
    odd = tmp_path / "odd.safetensors"
    odd.write_bytes(path.read_bytes())
    odd.with_suffix(".json").write_text(json.dumps({**side, "config": {**side["config"], "layers": 3}}))
    with pytest.raises(CheckpointError, match="unknown config field 'layers'"):
        load_mapper(odd)
    path.with_suffix(".json").unlink()
    with pytest.raises(CheckpointError, match="m.json' is missing beside it"):
        load_mapper(path)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_mapper(tmp_path / "nothing.safetensors")


def test_the_component_refuses_another_camera(tmp_path):
    from ans_debit.agent.components import LearnedMapper as Component
    from ans_debit.agent.config import LearnedMapperSettings
    from ans_debit.sim.camera import CameraConfig

    m = LearnedMapper(LearnedMapperConfig(width=8, input_px=64))
    save_mapper(m, tmp_path / "m.safetensors")
    settings = LearnedMapperSettings(checkpoint=str(tmp_path / "m.safetensors"))
    Component(settings, CameraConfig())
    with pytest.raises(ValueError, match="trained for a 112x112 camera, HFOV 90.0.*this camera is 112x112, HFOV 70"):
        Component(settings, CameraConfig(hfov_deg=70.0))


def test_the_component_calls_obstacles_above_its_threshold(tmp_path):
    """agent.learned.obstacle_threshold: obstacle cells are those whose sigmoid exceeds it (counted here from
    the raw logits), explored stays at 0.5; a stricter level marks a subset."""
    from ans_debit.agent.components import LearnedMapper as Component
    from ans_debit.agent.config import LearnedMapperSettings
    from ans_debit.sim.camera import CameraConfig

    torch.manual_seed(3)
    m = LearnedMapper(LearnedMapperConfig(design="bev", width=8, input_px=64, fc_dim=64))
    save_mapper(m, tmp_path / "m.safetensors")
    rgb = np.random.default_rng(0).integers(0, 256, (112, 112, 3), dtype=np.uint8)
    from mapping.checkpoints import load_mapper

    loaded = load_mapper(tmp_path / "m.safetensors").eval()
    with torch.no_grad():
        logits = loaded(loaded.preprocess(torch.from_numpy(rgb[None])))[0].numpy()
    prob = 1.0 / (1.0 + np.exp(-logits.astype(np.float64)))
    levels = tuple(float(q) for q in np.quantile(prob[0], [0.2, 0.5, 0.8]))  # three levels that split the cells
    got = {}
    for level in levels:
        comp = Component(
            LearnedMapperSettings(checkpoint=str(tmp_path / "m.safetensors"), obstacle_threshold=level), CameraConfig()
        )
        ego = comp.project({"rgb": rgb})
        got[level] = ego.obstacle.astype(bool)
        clear = np.abs(prob[0] - level) > 1e-6  # float32 inside the net: leave the cells right at the level
        assert np.array_equal(got[level][clear], (prob[0] > level)[clear]) and clear.mean() > 0.9
        clear = np.abs(prob[1] - 0.5) > 1e-6
        assert np.array_equal(ego.explored.astype(bool)[clear], (prob[1] > 0.5)[clear])
    lo, mid, hi = levels
    assert got[hi].sum() < got[mid].sum() < got[lo].sum()
    assert not (got[hi] & ~got[mid]).any()


def test_a_checkpoint_carries_its_obstacle_level(tmp_path):
    """None (the default) takes the checkpoint's level: its JSON's obstacle_threshold, else w / (1 + w) of a
    run trained with obstacle weight w, else 0.5; a bad level is a one-line CheckpointError."""
    import json

    from ans_debit.agent.components import LearnedMapper as Component
    from ans_debit.agent.config import LearnedMapperSettings
    from ans_debit.sim.camera import CameraConfig
    from mapping.checkpoints import load_mapper, obstacle_level
    from perception.checkpoints import CheckpointError

    assert obstacle_level({}, "x") == 0.5
    assert obstacle_level({"train": {"obstacle_weight": 3.0}}, "x") == 0.75
    assert obstacle_level({"train": {"obstacle_weight": 1.0}}, "x") == 0.5
    assert obstacle_level({"obstacle_threshold": 0.6, "train": {"obstacle_weight": 3.0}}, "x") == 0.6
    for bad in ({"obstacle_threshold": 1.0}, {"obstacle_threshold": "0.7"}, {"train": {"obstacle_weight": 0}}):
        with pytest.raises(CheckpointError, match="x: "):
            obstacle_level(bad, "x")
    m = LearnedMapper(LearnedMapperConfig(design="bev", width=8, input_px=64, fc_dim=64))
    save_mapper(m, tmp_path / "m.safetensors", {"train": {"obstacle_weight": 4.0}})
    assert load_mapper(tmp_path / "m.safetensors").obstacle_threshold == pytest.approx(0.8)
    comp = Component(LearnedMapperSettings(checkpoint=str(tmp_path / "m.safetensors")), CameraConfig())
    rgb = np.random.default_rng(1).integers(0, 256, (112, 112, 3), dtype=np.uint8)
    assert np.array_equal(comp.project({"rgb": rgb}).obstacle, comp.model.predict(rgb, 0.8).obstacle)
    side = tmp_path / "m.json"
    doc = json.loads(side.read_text())
    side.write_text(json.dumps(dict(doc, obstacle_threshold=-1)))
    with pytest.raises(CheckpointError, match="obstacle_threshold must be a number in \\(0, 1\\)"):
        load_mapper(tmp_path / "m.safetensors")


# ------------------------------------------------------------------------------------------ training
@pytest.mark.trains
def test_training_resumes_exactly(tmp_path, monkeypatch):
    from ans_debit.training.encoder import weights_sha256
    from perception import train as ptrain

    cfg = MapperTrainConfig(
        design="ans", width=4, input_px=64, fc_dim=16, steps=6, batch_size=4, eval_every=3, ckpt_every=3
    )
    data = MapperDataConfig(
        scenes_per_chunk=1, steps_per_chunk=2, goals=2, mix_chunks=2, workers=0, val_scenes=1, val_frames=12
    )
    full = tmp_path / "full"
    train(cfg, data, full, show_progress=False)
    # the same run stopped (Ctrl-C) right after its checkpoint at step 3, then resumed
    orig = ptrain.save_state

    def stop_at_3(path, model, opt, step, extra=None):
        orig(path, model, opt, step, extra)
        if step == 3:
            raise KeyboardInterrupt

    short = tmp_path / "short"
    monkeypatch.setattr(ptrain, "save_state", stop_at_3)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, data, short, show_progress=False)
    monkeypatch.setattr(ptrain, "save_state", orig)
    assert not (short / "model.safetensors").exists()
    train(cfg, data, short, resume=True, show_progress=False)
    a, c = (load_mapper(d / "model.safetensors") for d in (full, short))
    assert weights_sha256(a) == weights_sha256(c)
    assert (short / "eval.csv").read_text() == (full / "eval.csv").read_text()
    with pytest.raises(Exception, match="other settings"):
        train(MapperTrainConfig(**{**cfg.__dict__, "lr": 5e-4}), data, short, resume=True, show_progress=False)
    # a different seed trains other weights
    other = tmp_path / "other"
    train(MapperTrainConfig(**{**cfg.__dict__, "seed": 1, "obstacle_weight": 3.0}), data, other, show_progress=False)
    assert weights_sha256(load_mapper(other / "model.safetensors")) != weights_sha256(a)
    # the obstacle weight's level travels with the run and with its export: 3 / (1 + 3)
    from ans_debit.training.mapper import export

    assert load_mapper(full).obstacle_threshold == 0.5 and load_mapper(other).obstacle_threshold == 0.75
    export(other, tmp_path / "shipped.safetensors")
    assert json.loads((tmp_path / "shipped.json").read_text())["obstacle_threshold"] == 0.75
    assert load_mapper(tmp_path / "shipped.safetensors").obstacle_threshold == 0.75
    # a level chosen at export travels instead
    export(other, tmp_path / "chosen.safetensors", obstacle_threshold=0.6)
    assert load_mapper(tmp_path / "chosen.safetensors").obstacle_threshold == 0.6


@pytest.mark.trains
def test_a_run_starts_from_its_init_checkpoint_and_scores_its_second_label(tmp_path):
    """--init: the run's first weights are the checkpoint's (a run at a vanishing learning rate ends where it
    began; without --init it starts elsewhere); a checkpoint of other sizes, a missing file and a weight
    without a second label are one-line errors; the held-out figures come against the second label too."""
    from ans_debit.base.errors import UserError
    from ans_debit.training.encoder import weights_sha256

    start = LearnedMapper(LearnedMapperConfig(design="ans", width=4, input_px=64, fc_dim=16))
    torch.manual_seed(5)
    with torch.no_grad():  # weights no seeded build of the run makes
        for p in start.parameters():
            p.add_(0.05 * torch.randn_like(p))
    save_mapper(start, tmp_path / "start.safetensors", {})
    cfg = MapperTrainConfig(
        design="ans",
        width=4,
        input_px=64,
        fc_dim=16,
        steps=1,
        batch_size=2,
        eval_every=1,
        lr=1e-12,
        min_lr=0,
        warmup_steps=0,
        init=str(tmp_path / "start.safetensors"),
        aux_weight=1.0,
    )
    data = MapperDataConfig(
        scenes_per_chunk=1,
        steps_per_chunk=1,
        goals=1,
        mix_chunks=1,
        workers=0,
        val_scenes=1,
        val_frames=6,
        label="depth",
        aux_label="visible",
    )
    train(cfg, data, tmp_path / "a", show_progress=False)
    got = load_mapper(tmp_path / "a" / "model.safetensors")
    for (k, a), b in zip(got.named_parameters(), start.parameters()):  # (batch norm's statistics move)
        assert torch.allclose(a, b, atol=1e-6), k
    from ans_debit.base.rundir import file_sha as _file_sha
    from ans_debit.training.mapper import export

    started = json.loads((tmp_path / "a" / "init.json").read_text())
    assert started["sha256"] == _file_sha(tmp_path / "start.safetensors")
    export(tmp_path / "a", tmp_path / "out.safetensors")
    assert json.loads((tmp_path / "out.json").read_text())["card"]["init"]["sha256"] == started["sha256"]
    plain = MapperTrainConfig(**{**cfg.__dict__, "init": ""})
    train(plain, data, tmp_path / "b", show_progress=False)
    assert weights_sha256(load_mapper(tmp_path / "b" / "model.safetensors")) != weights_sha256(got)
    head = (tmp_path / "a" / "eval.csv").read_text().splitlines()[0].split(",")
    assert "obstacle_iou" in head and "aux_obstacle_iou" in head and "aux_explored_iou" in head
    wide = LearnedMapper(LearnedMapperConfig(design="ans", width=8, input_px=64, fc_dim=16))
    save_mapper(wide, tmp_path / "wide.safetensors", {})
    with pytest.raises(UserError, match="--init .* a mapper with width 8, this run's is 4"):
        train(MapperTrainConfig(**{**cfg.__dict__, "init": str(tmp_path / "wide.safetensors")}), data, tmp_path / "c")
    with pytest.raises(UserError, match="is not a file"):
        train(MapperTrainConfig(**{**cfg.__dict__, "init": str(tmp_path / "none.safetensors")}), data, tmp_path / "d")
    alone = MapperDataConfig(**{**data.__dict__, "aux_label": ""})
    with pytest.raises(UserError, match="--aux-weight needs --aux-label"):
        train(cfg, alone, tmp_path / "e", show_progress=False)
    with pytest.raises(ValueError, match="is --label already"):
        MapperDataConfig(label="visible", aux_label="visible").check()


# ---------------------------------------------------------------------------------- pose correction
def test_relative_motion_and_compose_invert():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = Pose2D(*rng.normal(size=2), float(rng.uniform(-3, 3)))
        b = Pose2D(*rng.normal(size=2), float(rng.uniform(-3, 3)))
        c = compose(a, relative_motion(a, b))
        assert c.x == pytest.approx(b.x) and c.z == pytest.approx(b.z)
        assert math.remainder(c.yaw - b.yaw, 2 * math.pi) == pytest.approx(0, abs=1e-12)
    # forward 1 m at yaw 0 is -Z; left is -X
    assert relative_motion(Pose2D(0, 0, 0), Pose2D(0, -1, 0))[:2] == pytest.approx((1, 0))
    assert relative_motion(Pose2D(0, 0, 0), Pose2D(-1, 0, 0))[:2] == pytest.approx((0, 1))


def _room_map(pose: Pose2D) -> tuple[GlobalMap, EgoMap]:
    """A map with an L of walls and a box, and the patch the agent at ``pose`` sees of it."""
    gm = GlobalMap(GridSpec(rows=200, cols=200, resolution_m=0.05, origin_x=-5.0, origin_z=-5.0))
    walls = np.zeros((200, 200), np.float32)
    walls[40:44, 60:160] = 1  # a wall 2.8-3 m ahead (z = -3)
    walls[40:140, 150:154] = 1  # a wall on the right
    walls[70:80, 80:90] = 1  # a box
    gm.data[0] = walls
    gm.data[1] = 1.0
    V = 64
    ego = np.zeros((2, V, V), np.float32)
    res = 0.05
    for i in range(V):
        for j in range(V):
            f, r = (V - 1 - i + 0.5) * res, (j - V // 2 + 0.5) * res
            x = pose.x - math.sin(pose.yaw) * f + math.cos(pose.yaw) * r
            z = pose.z - math.cos(pose.yaw) * f - math.sin(pose.yaw) * r
            rr, cc = gm.spec.world_to_cell(x, z)
            if abs(r) < f:  # a 90 deg fan
                ego[1, i, j] = 1
                ego[0, i, j] = walls[rr, cc]
    return gm, EgoMap(ego[0], ego[1])


def test_matching_recovers_an_offset_and_keeps_the_prior_without_structure():
    truth = Pose2D(0.02, 0.01, math.radians(3.0))
    gm, ego = _room_map(truth)
    cfg = CorrectionConfig(prior_weight=0.5)
    prior = Pose2D(truth.x + 0.05, truth.z - 0.025, truth.yaw - math.radians(0.75))
    best, info = match(gm, ego, prior, 0.05, cfg)
    assert info["matched"] and info["gain"] > 0
    err_before = math.hypot(prior.x - truth.x, prior.z - truth.z)
    assert math.hypot(best.x - truth.x, best.z - truth.z) < err_before / 2
    assert abs(best.yaw - truth.yaw) < abs(prior.yaw - truth.yaw) / 2
    # at the truth it stays
    same, _ = match(gm, ego, truth, 0.05, cfg)
    assert math.hypot(same.x - truth.x, same.z - truth.z) <= 0.025 + 1e-9
    # nothing to match: an empty patch or an empty map
    empty = EgoMap(np.zeros_like(ego.obstacle), ego.explored)
    assert match(gm, empty, prior, 0.05, cfg) == (prior, {"matched": False, "offset": (0.0, 0.0, 0.0), "gain": 0.0})
    blank = GlobalMap(gm.spec)
    assert match(blank, ego, prior, 0.05, cfg)[0] == prior


def test_corrected_pose_integrates_odometry_motion_from_its_own_estimate():
    src = CorrectedPose(CorrectionConfig(estimator=False))
    assert src({"pose": np.array([0.0, 0.0, 0.0])}) == Pose2D(0.0, 0.0, 0.0)
    src.estimate = Pose2D(1.0, 0.0, 0.0)  # as if a correction had moved it 1 m along +X
    p = src({"pose": np.array([0.0, -0.25, 0.0])})  # the odometry says: 0.25 m forward
    assert p.x == pytest.approx(1.0) and p.z == pytest.approx(-0.25) and p.yaw == pytest.approx(0.0)


def test_default_navigator_uses_no_depth_and_no_ground_truth():
    from ans_debit.agent.components import BASE_SENSORS, is_oracle_config, sensors_of
    from ans_debit.agent.config import AgentConfig
    from ans_debit.runs.config import RunConfig

    a = RunConfig().agent
    assert (a.mapper, a.pose, a.perception) == ("learned", "corrected", "debit")
    assert sensors_of(a) == BASE_SENSORS and "depth" not in sensors_of(a)
    assert not is_oracle_config(a)
    assert RunConfig().env.odometry.model == "locobot"
    assert sensors_of(AgentConfig(mapper="depth")) == BASE_SENSORS + ("depth",)
    assert MapConfig().resolution_m == 0.05


# ---------------------------------------------------------------------------------- pose estimator
def test_warp_previous_moves_cells_the_way_the_agent_moved():
    from mapping.pose_estimator import warp_previous

    V, res = 64, 0.05
    prev = np.zeros((2, V, V))
    prev[0, 30, 20] = 1  # 1.675 m ahead, 0.575 m to the left
    assert np.argwhere(warp_previous(prev, (0.0, 0.0, 0.0), res)[0]).tolist() == [[30, 20]]
    assert np.argwhere(warp_previous(prev, (0.25, 0.0, 0.0), res)[0]).tolist() == [[35, 20]]  # 5 cells nearer
    assert np.argwhere(warp_previous(prev, (0.0, 0.25, 0.0), res)[0]).tolist() == [[30, 25]]  # stepped left
    # turning left by the angle of the point's bearing puts it straight ahead, at the same range
    f, r = (V - 1 - 30 + 0.5) * res, (20 - V // 2 + 0.5) * res
    got = np.argwhere(warp_previous(prev, (0.0, 0.0, math.atan2(-r, f)), res)[0])
    assert 1 <= len(got) <= 2 and all(abs(c - V // 2) <= 1 for c in got[:, 1])  # nearest cell: may land twice
    assert all(abs((V - 1 - g + 0.5) * res - math.hypot(f, r)) < 2 * res for g in got[:, 0])


@pytest.mark.trains
def test_pose_estimator_fits_residuals_of_trajectories():
    """Trajectories under LoCoBot noise carry learnable residuals (the turns' sideways and yaw biases): the
    estimator fits them, measured in eval mode (no dropout) before and after."""
    from ans_debit.training.pose import PoseDataConfig, inputs, trajectories
    from mapping.pose_estimator import PoseEstimator, PoseEstimatorConfig

    torch.manual_seed(0)
    d = trajectories("procedural:v1/3", PoseDataConfig(steps_per_trajectory=40), 2, 0)
    assert d["target"].shape == (80, 3) and abs(d["target"][:, 1]).max() > 0.01  # 2 cm sideways per turn
    m = PoseEstimator(PoseEstimatorConfig(fc_dim=64))
    x = torch.from_numpy(inputs(m, d["prev"], d["cur"], d["sensed"]))
    y = torch.from_numpy(d["target"]) / torch.tensor(m.config.target_scale, dtype=torch.float32)

    def eval_loss():
        with torch.no_grad():
            return ((m.eval()(x) - y) ** 2).mean().item()

    before = eval_loss()
    opt = torch.optim.Adam(m.parameters(), 1e-3)
    for _ in range(80):
        m.train()
        loss = ((m(x) - y) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert eval_loss() < 0.5 * before
    res = m.eval().residual(d["prev"][0], d["cur"][0], tuple(d["sensed"][0]))
    assert len(res) == 3 and all(math.isfinite(v) for v in res)


def test_pose_samples_from_the_learned_mappers_patches(tmp_path, capsys):
    """--patches learned: the same trajectories (motions and targets) with the given mapper's patches; a mapper
    whose output biases say "obstacle everywhere, nothing explored" shows in every sample."""
    from ans_debit.training.pose import PoseDataConfig, trajectories
    from tests.test_rundir import call

    m = LearnedMapper(LearnedMapperConfig(design="ans", width=4, input_px=64, fc_dim=16)).eval()
    with torch.no_grad():
        m.deconv[-1].weight.zero_()
        m.deconv[-1].bias.copy_(torch.tensor([10.0, -10.0]))
    save_mapper(m, tmp_path / "m.safetensors")
    base = PoseDataConfig(steps_per_trajectory=5)
    dep = trajectories("procedural:v1/3", base, 1, 0)
    lrn = trajectories(
        "procedural:v1/3",
        PoseDataConfig(steps_per_trajectory=5, patches="learned", mapper_checkpoint=str(tmp_path / "m.safetensors")),
        1,
        0,
    )
    np.testing.assert_array_equal(dep["target"], lrn["target"])
    np.testing.assert_array_equal(dep["sensed"], lrn["sensed"])
    assert (lrn["cur"][:, 0] == 1).all() and (lrn["cur"][:, 1] == 0).all()
    assert not (dep["cur"][:, 0] == 1).all()
    code, _, err = call(
        capsys, "train", "pose", "--mapper-checkpoint", tmp_path / "m.safetensors", "--out", tmp_path / "p"
    )
    assert code == 2 and "--patches learned" in err and "Traceback" not in err
    code, _, err = call(
        capsys,
        "train",
        "pose",
        "--patches",
        "learned",
        "--mapper-checkpoint",
        tmp_path / "none.safetensors",
        "--out",
        tmp_path / "q",
    )
    assert code == 2 and "does not exist" in err and "Traceback" not in err


def test_missing_or_mismatched_mapping_checkpoints_are_one_line_errors(tmp_path, monkeypatch, capsys):
    import mapping.checkpoints as mc
    from tests.test_rundir import assert_one_line_error, call

    monkeypatch.setattr(mc, "WEIGHTS", tmp_path / "gone")
    code, _, err = call(capsys, "run", "--episodes", "1", "--out", tmp_path / "r")
    assert_one_line_error(code, err, "missing from this installation")
    assert "--set agent.learned.checkpoint=FILE" in err and not (tmp_path / "r").exists()
    # a mapper for another camera
    save_mapper(LearnedMapper(LearnedMapperConfig(width=8, input_px=64)), tmp_path / "m.safetensors")
    code, _, err = call(
        capsys,
        "run",
        "--episodes",
        "1",
        "--set",
        f"agent.learned.checkpoint={tmp_path / 'm.safetensors'}",
        "--set",
        "env.camera.hfov_deg=60",
        "--pose",
        "odometry",
        "--out",
        tmp_path / "r2",
    )
    assert_one_line_error(code, err, "trained for a 112x112 camera, HFOV 90.0")
    # a DEBiT checkpoint given as the pose estimator
    from perception.checkpoints import shipped

    code, _, err = call(
        capsys,
        "run",
        "--episodes",
        "1",
        "--mapper",
        "depth",
        "--set",
        f"agent.correction.estimator_checkpoint={shipped()}",
        "--out",
        tmp_path / "r3",
    )
    assert_one_line_error(code, err, "holds a debit model, not a pose model")


def test_eval_mapper_reports_frames_and_whole_episode_maps(tmp_path, capsys):
    from tests.test_rundir import call

    save_mapper(
        LearnedMapper(LearnedMapperConfig(width=8, input_px=64, fc_dim=32, design="ans")), tmp_path / "m.safetensors"
    )
    code, out, err = call(
        capsys,
        "eval",
        "mapper",
        "--checkpoint",
        tmp_path / "m.safetensors",
        "--scenes",
        "1",
        "--frames",
        "12",
        "--episodes",
        "1",
        "--max-steps",
        "15",
        "--out",
        tmp_path / "ev",
        "--json",
    )
    assert code == 0, err
    res = json.loads(out)
    for k in ("obstacle_iou", "explored_iou", "obstacle_f1", "explored_f1", "frames"):
        assert k in res and res["constant"][k] is not None
    assert res["frames"] == 12 and res["design"] == "ans"
    # every label scored on the same frames; the headline is the depth projection's
    assert set(res["by_label"]) == {"depth", "visible", "anticipated"}
    assert res["by_label"]["depth"]["obstacle_iou"] == res["obstacle_iou"]
    lab = res["by_label"]
    assert lab["visible"]["constant"]["explored_iou"] != lab["anticipated"]["constant"]["explored_iou"]
    assert res["by_label"]["visible"]["constant"]["frames"] == 12
    # the labels against each other, and the bound that agreement puts on any one mapper
    agree = res["label_agreement"]
    assert set(agree) == {"depth_vs_visible", "depth_vs_anticipated", "visible_vs_anticipated"}
    assert 0 < agree["depth_vs_visible"]["explored_iou"] < 1
    assert agree["visible_vs_anticipated"]["explored_iou"] > agree["depth_vs_anticipated"]["explored_iou"]
    for a, b in (("depth", "visible"), ("depth", "anticipated"), ("visible", "anticipated")):
        for k in ("obstacle_iou", "explored_iou"):
            assert lab[a][k] + lab[b][k] <= 1 + agree[f"{a}_vs_{b}"][k] + 0.05
    ep = res["episodes"]
    assert ep["count"] == 1 and ep["explored_area_error_m2"] is not None
    assert (tmp_path / "ev" / "mapper-frames.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "ev" / "eval-mapper.json").read_text()) == res
    rec = json.loads((tmp_path / "ev" / "episodes" / "episodes.jsonl").read_text().splitlines()[0])
    assert rec["true_explored_area_m2"] > 0 and "map_obstacle_iou" in rec


def test_runs_record_the_drift_of_the_pose_and_of_raw_odometry():
    from dataclasses import replace

    from ans_debit.runs.config import RunConfig
    from ans_debit.runs.episode_sets import stratified_order
    from ans_debit.runs.runner import run_one
    from ans_debit.sim.envs import shipped_episodes
    from ans_debit.sim.motion import OdometryConfig

    ep = stratified_order(shipped_episodes("val"))[2]  # a hard one: it does not end before step 100
    base = RunConfig()
    base = replace(base, env=replace(base.env, max_steps=100))

    def rec(pose, model="locobot"):
        cfg = replace(
            base,
            agent=replace(base.agent, mapper="depth", pose=pose, perception="none"),
            env=replace(base.env, odometry=OdometryConfig(model=model)),
        )
        return run_one(cfg, 0, ep)

    odo = rec("odometry")
    assert odo["steps"] == 100 and odo["pose_error_m"] == odo["odometry_error_m"] and odo["pose_error_m"][0] > 0.05
    assert odo["odometry_error_deg"][0] > 2.0  # 36 left turns of the first spin alone make 7 deg
    gt = rec("gt")
    assert gt["pose_error_m"] == [0.0] and gt["pose_error_deg"] == [0.0] and gt["odometry_error_m"][0] > 0.05
    quiet = rec("odometry", "none")
    assert quiet["odometry_error_m"] == [0.0] and quiet["odometry_error_deg"] == [0.0]
    assert 0 < gt["map_obstacle_iou"] <= 1 and gt["true_explored_area_m2"] > 1


def test_corrected_pose_adds_the_estimators_residual_to_the_sensed_motion():
    class Stub:  # a fixed residual: 10 cm more forward and 1 deg more to the left than the odometry says
        config = type("C", (), {"vision_range_cells": 64})()

        def __init__(self):
            self.seen = []

        def residual(self, prev, cur, sensed):
            self.seen.append((prev.shape, cur.shape, sensed))
            return (0.1, 0.0, math.radians(1.0))

    src = CorrectedPose(CorrectionConfig(estimator=False, matching=False))
    src.model = Stub()
    ego = EgoMap(np.zeros((64, 64), np.float32), np.zeros((64, 64), np.float32))
    gm = GlobalMap(GridSpec(rows=10, cols=10, resolution_m=0.05, origin_x=0.0, origin_z=0.0))
    p0 = src({"pose": np.array([0.0, 0.0, 0.0])})
    assert src.correct(p0, ego, gm, 0.05) == Pose2D(0.0, 0.0, 0.0) and src.model.seen == []  # nothing before
    p1 = src({"pose": np.array([0.0, -0.25, 0.0])})  # the odometry: 0.25 m forward
    assert p1.z == pytest.approx(-0.25)
    q = src.correct(p1, ego, gm, 0.05)
    assert q.z == pytest.approx(-0.35) and q.x == pytest.approx(0.0) and math.degrees(q.yaw) == pytest.approx(1.0)
    assert src.model.seen[0][:2] == ((2, 64, 64), (2, 64, 64)) and src.model.seen[0][2][0] == pytest.approx(0.25)
    # the next step starts from the corrected estimate
    p2 = src({"pose": np.array([0.0, -0.25, 0.0])})  # no motion
    assert (p2.x, p2.z, p2.yaw) == pytest.approx((q.x, q.z, q.yaw))


@pytest.mark.parametrize("design", ["ans", "depth", "bev"])
def test_inference_layout_gives_the_training_layouts_output(design):
    """Without gradients the deep stages run in NCHW (``NCHW_FROM_STAGE``), with them channels-last: the same
    outputs up to float rounding, and the inference layout really is the other one."""
    import mapping.learned as L

    torch.manual_seed(0)
    m = LearnedMapper(LearnedMapperConfig(design=design, width=8, fc_dim=32)).eval()
    x = m.preprocess(torch.from_numpy(np.random.default_rng(0).integers(0, 255, (2, 112, 112, 3), dtype=np.uint8)))
    with torch.no_grad():
        fast = m(x)
        feats = m.encoder(x)
    slow = m(x)
    assert torch.allclose(fast, slow.detach(), atol=1e-4, rtol=1e-4)
    assert feats[L.NCHW_FROM_STAGE + 1].is_contiguous()
    assert not feats[L.NCHW_FROM_STAGE].is_contiguous()  # the earlier stages stay channels-last
