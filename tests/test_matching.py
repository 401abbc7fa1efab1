"""The feature-matching goal detector on rendered views with known relative poses, and the perception
components (matching, DEBiT) in the navigator."""

import math

import numpy as np
import pytest

from ans_debit.sim.render import CameraConfig, Renderer
from mapping.frames import camera_to_world
from perception.matching import FeatureMatcher, MatchingConfig, calibrate, intrinsics
from perception.rpev_metrics import rotation_error_deg


@pytest.fixture(scope="module")
def apartment_views(apartment):
    """A goal view in procedural:v1/10000 with an open view ahead (median depth > 1.5 m) and room behind."""
    r = Renderer(apartment)
    g = apartment.navgrid
    rng = np.random.default_rng(0)
    while True:
        x, z = (float(v) for v in g.sample_navigable(rng, 1)[0])
        yaw = float(rng.uniform(-180, 180))
        a = math.radians(yaw)
        if np.median(view(r, x, z, yaw)[2]) > 1.5 and g.is_navigable(x + 0.8 * math.sin(a), z + 0.8 * math.cos(a)):
            return r, x, z, yaw


def view(r, x, z, yaw_deg):
    T = camera_to_world(x, z, math.radians(yaw_deg), 1.25)
    f = r.render_T(T, CameraConfig())
    return T, f.rgb, f.depth


def _match(r, goal, obs, **cfg):
    _, grgb, _ = view(r, *goal)
    _, orgb, odepth = view(r, *obs)
    m = FeatureMatcher(MatchingConfig(**cfg))
    m.set_goal(grgb)
    return m(orgb, odepth)


def test_the_same_view_and_a_view_from_behind(apartment_views):
    r, x, z, yaw = apartment_views
    a = math.radians(yaw)
    same = _match(r, (x, z, yaw), (x, z, yaw))
    assert same.inliers >= 20 and same.v > 0 and np.linalg.norm(same.t) < 0.05
    assert rotation_error_deg(same.R[None], np.eye(3)[None])[0] < 1.0
    # 0.8 m behind the goal camera, same heading: the goal camera is 0.8 m straight ahead, metric from depth
    back = _match(r, (x, z, yaw), (x + 0.8 * math.sin(a), z + 0.8 * math.cos(a), yaw))
    assert back.inliers >= 8 and np.linalg.norm(back.t - [0.0, 0.0, 0.8]) < 0.25, back.t
    assert rotation_error_deg(back.R[None], np.eye(3)[None])[0] < 5.0
    # the essential-matrix geometry gets the direction, the depth gives the scale
    ess = _match(r, (x, z, yaw), (x + 0.8 * math.sin(a), z + 0.8 * math.cos(a), yaw), geometry="essential")
    assert ess.inliers >= 8 and ess.t[2] > 0.4


def test_matching_recovers_a_turn(apartment_views):
    r, x, z, yaw = apartment_views
    res = _match(r, (x, z, yaw), (x, z, yaw + 20.0))  # the observation turned 20 deg left
    b = math.radians(20.0)  # the goal axis appears 20 deg to the right: R @ z = (sin 20, 0, cos 20)
    expect = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    assert res.inliers >= 8 and rotation_error_deg(res.R[None], expect[None])[0] < 4.0
    assert np.linalg.norm(res.t) < 0.3


def test_no_goal_in_view_means_v_zero(apartment_views):
    r, x, z, yaw = apartment_views
    res = _match(r, (x, z, yaw), (x, z, yaw + 180.0))  # looking the other way
    assert res.patch_fraction < 0.1
    m = FeatureMatcher()
    m.set_goal(np.full((112, 112, 3), 128, np.uint8))  # a featureless goal image
    _, orgb, odepth = view(r, x, z, yaw)
    assert m(orgb, odepth).v == 0.0 and m(orgb, odepth).inliers == 0


def test_calibration_and_bad_settings():
    f = np.array([0.0, 0.1, 0.2, 0.4, 0.8])
    a, b = calibrate(f, 0.5 * f + 0.1)
    assert a == pytest.approx(0.5) and b == pytest.approx(0.1)
    assert calibrate(np.zeros(4), np.ones(4)) == (1.0, 0.0)
    with pytest.raises(ValueError, match="unknown detector"):
        FeatureMatcher(MatchingConfig(detector="surf"))
    with pytest.raises(ValueError, match="unknown geometry"):
        FeatureMatcher(MatchingConfig(geometry="homography"))
    K = intrinsics(112, 112, 90.0)
    assert K[0, 0] == pytest.approx(56.0) and K[0, 2] == 56.0


def test_the_navigator_runs_with_the_learned_perception_interfaces(tmp_path):
    """--perception matching (sees depth) and --perception debit (a random checkpoint): the goal is encoded
    once per episode and the cross-attention is kept for the recording."""
    import torch

    from ans_debit.agent.components import is_oracle_config
    from ans_debit.agent.config import AgentConfig, DebitPerceptionConfig
    from ans_debit.agent.navigator import ANSAgent
    from ans_debit.sim.envs import ImageNavEnv, shipped_episodes
    from perception.checkpoints import save
    from perception.config import variant
    from perception.model import Binocular

    torch.manual_seed(0)
    ckpt = tmp_path / "p.safetensors"
    save(Binocular(variant("debit-p")), ckpt)
    eps = shipped_episodes("val")[:1]
    for cfg in (
        AgentConfig(mapper="depth", pose="odometry", perception="matching"),
        AgentConfig(mapper="depth", pose="odometry", perception="debit", debit=DebitPerceptionConfig(str(ckpt))),
    ):
        assert not is_oracle_config(cfg)
        agent = ANSAgent(cfg)
        env = ImageNavEnv(episodes=eps, depth_sensor=True)
        obs, _ = env.reset(seed=0, options={"episode_index": 0})
        agent.reset(0, None)
        calls = []
        if cfg.perception == "debit":
            model = agent.perception.model

            def counting(img, keep=None, orig=model.encode, calls=calls):
                calls.append(1)
                return orig(img, keep)

            model.encode = counting
        for _ in range(6):
            obs, *_ = env.step(agent.act({k: obs[k] for k in agent.sensors}))
        if cfg.perception == "debit":
            del model.encode  # the cached model gets its own method back
        assert agent.last_rpev is not None and np.isfinite(agent.last_rpev.t).all()
        if cfg.perception == "debit":
            assert len(calls) == 1 + 6  # the goal once, then each observation
            assert agent.perception.attention.shape == (49, 49)
            assert "depth" in agent.sensors  # (the depth mapper's, not the detector's)


def test_run_with_debit_and_bad_checkpoints_on_the_command_line(tmp_path, capsys):
    import torch

    from perception.checkpoints import save
    from perception.config import variant
    from perception.model import Binocular
    from tests.test_rundir import assert_one_line_error, call

    torch.manual_seed(0)
    ckpt = tmp_path / "p.safetensors"
    save(Binocular(variant("debit-p")), ckpt)
    code, out, err = call(
        capsys,
        "run",
        "--perception",
        "debit",
        "--checkpoint",
        ckpt,
        "--episodes",
        "1",
        "--max-steps",
        "5",
        "--out",
        tmp_path / "r",
        "--json",
    )
    assert code == 0, err
    import json

    cfg = json.loads((tmp_path / "r" / "config.json").read_text())
    assert cfg["agent"]["debit"]["checkpoint"] == str(ckpt) and len(cfg["agent"]["debit"]["checkpoint_sha256"]) == 64
    (tmp_path / "bad.pth").write_bytes(b"not a checkpoint")
    for args, msg in (
        (["--perception", "debit", "--checkpoint", tmp_path], "directory without model.safetensors"),
        (["--perception", "debit", "--checkpoint", tmp_path / "none.pth"], "does not exist"),
        (["--perception", "debit", "--checkpoint", tmp_path / "bad.pth"], "not a readable torch file"),
    ):
        code, _, err = call(capsys, "run", *args, "--episodes", "1", "--out", tmp_path / "r2")
        assert_one_line_error(code, err, msg)
    assert not (tmp_path / "r2").exists()


def test_the_looks_verifier_is_its_own_encoder_recorded_by_hash_and_a_bad_one_is_refused(tmp_path, capsys):
    """``agent.debit.verify_checkpoint``: the verifier given the shipped checkpoint predicts what the detector
    itself does for the same goal and view; another checkpoint predicts otherwise, and loading it keeps the
    detector's model (both stay loaded). A run records the verifier's content hash (the file and its JSON, as
    hashlib reads them); a verifier that does not exist is one line, before the run directory is made."""
    import hashlib
    import json

    import torch

    from ans_debit.agent.components import DebitPerception, debit_model
    from ans_debit.agent.config import DebitPerceptionConfig
    from perception.checkpoints import SHIPPED, save
    from perception.config import variant
    from perception.model import Binocular
    from tests.test_rundir import assert_one_line_error, call

    rng = np.random.default_rng(1)
    goal = rng.integers(0, 256, (112, 112, 3), dtype=np.uint8)
    obs = {"rgb": rng.integers(0, 256, (112, 112, 3), dtype=np.uint8)}
    same = DebitPerception(DebitPerceptionConfig(verify_checkpoint=str(SHIPPED)))
    same.reset(goal)
    a, b = same(obs), same.verify(obs)
    assert np.array_equal(a.t, b.t) and np.array_equal(a.R, b.R) and a.v == b.v and same.verify_calls == 1
    torch.manual_seed(0)
    ckpt = tmp_path / "p.safetensors"
    save(Binocular(variant("debit-p")), ckpt)
    shipped_model = debit_model(None)
    other = DebitPerception(DebitPerceptionConfig(verify_checkpoint=str(ckpt)))
    assert other.model is shipped_model and other.verifier is not shipped_model
    assert debit_model(None) is shipped_model and debit_model(str(ckpt)) is other.verifier  # (not loaded again)
    other.reset(goal)
    c = other.verify(obs)
    assert not np.allclose(c.t, a.t) and other(obs).v == a.v
    assert DebitPerception(DebitPerceptionConfig()).verify(obs) is None

    code, _, err = call(
        capsys, "run", "--episodes", "1", "--max-steps", "3", "--set", f"agent.debit.verify_checkpoint={ckpt}",
        "--out", tmp_path / "r", "--json",
    )  # fmt: skip
    assert code == 0, err
    cfg = json.loads((tmp_path / "r" / "config.json").read_text())["agent"]["debit"]
    want = hashlib.sha256(ckpt.read_bytes() + ckpt.with_suffix(".json").read_bytes()).hexdigest()
    assert cfg["verify_checkpoint"] == str(ckpt) and cfg["verify_checkpoint_sha256"] == want
    code, _, err = call(
        capsys, "run", "--episodes", "1", "--set", f"agent.debit.verify_checkpoint={tmp_path / 'none.safetensors'}",
        "--out", tmp_path / "r2",
    )  # fmt: skip
    assert_one_line_error(code, err, "does not exist")
    assert not (tmp_path / "r2").exists()
    code, _, err = call(
        capsys, "run", "--episodes", "1", "--set", "agent.debit.verify_rule=both", "--out", tmp_path / "r3"
    )
    assert_one_line_error(code, err, "'agent.debit.verify_rule' = 'both' is not one of replace, either")


def test_a_missing_shipped_encoder_is_one_line_that_says_how_to_fix_it(tmp_path, capsys, monkeypatch):
    import perception.checkpoints as ck
    from tests.test_rundir import assert_one_line_error, call

    monkeypatch.setattr(ck, "SHIPPED", tmp_path / "gone" / "debit-n.safetensors")
    code, _, err = call(capsys, "run", "--episodes", "1", "--out", tmp_path / "r")
    assert_one_line_error(code, err, "missing from this installation")
    assert "--checkpoint" in err and not (tmp_path / "r").exists()
    code, _, err = call(capsys, "eval", "rpev", "--scenes", "procedural:v1/10000", "--pairs", "5")
    assert_one_line_error(code, err, "missing from this installation")


def test_the_object_point_is_what_the_goal_image_shows_at_its_centre(apartment_views):
    """object_t (Instance-ImageNav's keypoints estimate): from 0.8 m behind the goal camera, the matches
    nearest the goal image's centre back-projected with the observation's depth land on the surface the goal
    camera's centre pixel sees (the reference: the goal view's own depth at its centre, in the world)."""
    r, x, z, yaw = apartment_views
    a = math.radians(yaw)
    Tg, grgb, gdepth = view(r, x, z, yaw)
    c = gdepth.shape[0] // 2
    centre = np.median(gdepth[c - 8 : c + 8, c - 8 : c + 8])
    P = Tg @ np.array([0.0, 0.0, float(centre), 1.0])  # (the central pixels' rays are within 4 deg of the axis)
    To, orgb, odepth = view(r, x + 0.8 * math.sin(a), z + 0.8 * math.cos(a), yaw)
    m = FeatureMatcher()
    m.set_goal(grgb)
    res = m(orgb, odepth)
    assert res.object_t is not None
    expect = (np.linalg.inv(To) @ P)[:3]
    assert np.linalg.norm(res.object_t - expect) < 0.35 * max(1.0, float(centre)), (res.object_t, expect)
    assert m(orgb, None).object_t is None  # no depth, no point
