"""The complete run config: one source of defaults, strict JSON round trips, typed overrides, diffs."""

import json
import math

import pytest

from ans_debit.base.configtools import (
    ConfigError,
    apply_override,
    first_difference,
    from_dict,
    get_value,
    leaves,
    to_dict,
)
from ans_debit.cli import main
from ans_debit.runs.config import CHOICES, RANGES, RESOLVED_KEYS, RunConfig, check


def test_round_trip_through_json():
    cfg = apply_override(apply_override(RunConfig(), "agent.switch.gate_m=1.0"), "episodes.num_episodes=7")
    back = from_dict(RunConfig, json.loads(json.dumps(to_dict(cfg))))
    assert back == cfg and back.agent.switch.gate_m == 1.0 and back.episodes.num_episodes == 7


def test_every_numeric_leaf_has_a_range_and_ranges_name_real_keys():
    keys = leaves(RunConfig)
    numeric = {k for k, tp in keys.items() if any(t in str(tp) for t in ("int", "float"))}
    assert numeric == set(RANGES), numeric ^ set(RANGES)
    assert set(CHOICES) <= set(keys) and set(RESOLVED_KEYS) <= set(keys)


def test_defaults_pass_their_own_checks():
    assert check(RunConfig()) == RunConfig()
    for key in RANGES:  # the default of every ranged field is inside its range
        v = get_value(RunConfig(), key)
        if v is not None:
            lo, hi, lo_in, hi_in = RANGES[key]
            assert (v >= lo if lo_in else v > lo) and (v <= hi if hi_in else v < hi), key


@pytest.mark.parametrize(
    "assignment,key,value",
    [
        ("agent.switch.gate_m=1.0", "agent.switch.gate_m", 1.0),
        ("agent.switch.gate_m=2", "agent.switch.gate_m", 2.0),
        ("env.max_steps=500", "env.max_steps", 500),
        ("agent.planner.use_window=false", "agent.planner.use_window", False),
        ("agent.initial_spin=YES", "agent.initial_spin", True),
        ("episodes.num_episodes=none", "episodes.num_episodes", None),
        ("episodes.split=test", "episodes.split", "test"),
        (" seed = 3 ", "seed", 3),
    ],
)
def test_overrides_are_typed(assignment, key, value):
    got = get_value(apply_override(RunConfig(), assignment), key)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize(
    "assignment,msg",
    [
        ("agent.switch.gatem=1", "did you mean 'agent.switch.gate_m'"),
        ("agent.switch=1", "is a section"),
        ("env.max_steps=1.5", "takes an integer"),
        ("agent.switch.gate_m=abc", "takes a number"),
        ("agent.switch.gate_m=nan", "finite"),
        ("agent.switch.gate_m=inf", "finite"),
        ("agent.planner.use_window=maybe", "true or false"),
        ("env.max_steps=none", "takes an integer"),
        ("agent.mapper=", "takes a string"),
        ("no_equals_sign", "dotted.key=value"),
    ],
)
def test_bad_overrides_name_the_key(assignment, msg):
    with pytest.raises(ConfigError, match=msg):
        apply_override(RunConfig(), assignment)


@pytest.mark.parametrize(
    "assignment,msg",
    [
        ("agent.switch.threshold=1.5", "'agent.switch.threshold' = 1.5 is outside [0, 1]"),
        ("agent.switch.gate_m=-1", "must be greater than 0"),
        ("env.camera.hfov_deg=180", "is outside [1, 179)"),
        ("agent.mapper=lidar", "unknown mapper 'lidar'"),
        ("episodes.task=objectnav", "not one of imagenav, instance_imagenav"),
        ("agent.planner.min_dilation_cells=5", "larger than 'agent.planner.dilation_cells'"),
        ("episodes.split=none", "no episodes"),
        ("agent.map.fusion=mean", "'agent.map.fusion' = 'mean' is not one of max, logodds"),
        ("agent.map.hit=0", "'agent.map.hit'"),
        ("agent.look_every_m=0", "'agent.look_every_m' = 0.0 must be greater than 0"),
        ("agent.look_min_new_m2=-1", "'agent.look_min_new_m2' = -1.0 must be at least 0"),
        ("agent.frontier.start_distance_scale_m=-2", "must be greater than 0"),
        ("agent.planner.probe_cells=-1", "'agent.planner.probe_cells' = -1 "),
        ("agent.switch.approach_max_steps=-1", "'agent.switch.approach_max_steps' = -1 "),
        ("agent.switch.probe_max_steps=-2", "'agent.switch.probe_max_steps' = -2 "),
        ("agent.switch.reject_for_steps=-1", "'agent.switch.reject_for_steps' = -1 "),
    ],
)
def test_check_refuses_out_of_range_values(assignment, msg):
    with pytest.raises(ConfigError) as e:
        check(apply_override(RunConfig(), assignment))
    assert msg in str(e.value)


def test_from_dict_is_strict():
    d = to_dict(RunConfig())
    d["agent"]["switch"]["gate"] = 1.0
    with pytest.raises(ConfigError, match="unknown config key 'agent.switch.gate'"):
        from_dict(RunConfig, d)
    d = to_dict(RunConfig())
    d["env"]["max_steps"] = "1000"
    with pytest.raises(ConfigError, match="'env.max_steps' must be an integer"):
        from_dict(RunConfig, d)
    d = to_dict(RunConfig())
    del d["agent"]["planner"]
    with pytest.raises(ConfigError, match="'agent.planner' is missing"):
        from_dict(RunConfig, d)
    d = to_dict(RunConfig())
    d["agent"]["switch"]["threshold"] = True  # a bool is not a number here
    with pytest.raises(ConfigError, match="threshold"):
        from_dict(RunConfig, d)


def test_first_difference_names_the_first_differing_key_in_declaration_order():
    a = to_dict(RunConfig())
    b = to_dict(apply_override(apply_override(RunConfig(), "env.max_steps=5"), "agent.switch.gate_m=2"))
    assert first_difference(a, b) == ("agent.switch.gate_m", 1.5, 2.0)
    assert first_difference(a, a) is None
    b = dict(a, extra=1)
    assert first_difference(a, b) == ("extra", "<missing>", 1)


def test_config_command_prints_the_dataclass_defaults(capsys):
    assert main(["config"]) == 0
    assert json.loads(capsys.readouterr().out) == to_dict(RunConfig())
    assert main(["config", "--threshold", "0.3", "--set", "agent.switch.gate_m=1.0"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["agent"]["switch"] == {**to_dict(RunConfig())["agent"]["switch"], "threshold": 0.3, "gate_m": 1.0}
    assert main(["config", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(leaves(RunConfig)) and any(x.startswith("agent.switch.gate_m = 1.5") for x in lines)


def test_help_shows_the_dataclass_defaults(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    d = RunConfig()
    assert f"(default: {d.agent.switch.threshold}; config key agent.switch.threshold)" in out
    assert f"(default: {d.env.max_steps}; config key env.max_steps)" in out
    assert f"(default: {d.env.odometry.noise_level}; config key env.odometry.noise_level)" in out
    assert math.isfinite(d.agent.switch.threshold)
