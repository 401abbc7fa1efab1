"""The plug-in components and the agent contract: an agent sees only its sensors; privileged state reaches
only the oracles, through the handle."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ans_debit.agent.components import KINDS, REGISTRY, is_oracle_config, sensors_of
from ans_debit.agent.config import AgentConfig
from ans_debit.agent.navigator import ANSAgent
from ans_debit.cli import main
from ans_debit.runs.episode_sets import stratified_order
from ans_debit.sim.envs import ImageNavEnv, shipped_episodes
from ans_debit.sim.motion import OdometryConfig
from ans_debit.sim.privileged import EnvPrivileged
from ans_debit.tools.layout import imports_of, modules_of, wing_of, wrong_way_imports
from tests.conftest import box_room

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("kind,name", [(k, n) for k in KINDS for n in REGISTRY[k]])
def test_oracles_are_exactly_the_components_named_gt_or_oracle(kind, name):
    assert REGISTRY[kind][name].oracle == (name in ("gt", "oracle"))


def test_sensors_come_from_the_configured_components():
    assert sensors_of(AgentConfig()) == ("rgb", "imagegoal", "pose")  # the default: learned mapper, no depth
    assert sensors_of(AgentConfig(mapper="depth")) == ("rgb", "imagegoal", "pose", "depth")
    assert not is_oracle_config(AgentConfig())
    assert not is_oracle_config(AgentConfig(perception="none"))
    assert is_oracle_config(AgentConfig(perception="none", pose="gt"))
    assert is_oracle_config(AgentConfig(kind="shortest-path", perception="none"))


class Forbidden:
    """A privileged handle / attribute that raises on any use."""

    def __getattr__(self, name):
        raise AssertionError(f"privileged access: {name}")


class SensorsOnlyEnv:
    """The env as a non-oracle agent may see it: observations restricted to its declared sensors, no
    attribute of the simulator reachable."""

    def __init__(self, env, sensors):
        self._env, self._sensors = env, sensors

    def _only(self, obs):
        return {k: obs[k] for k in self._sensors}

    def reset(self, **kw):
        obs, _ = self._env.reset(**kw)
        return self._only(obs)

    def step(self, a):
        obs, _, term, _, _ = self._env.step(a)
        return self._only(obs), term


def _sensor_rollout(cfg: AgentConfig, steps: int = 60) -> ANSAgent:
    eps = stratified_order(shipped_episodes("val"))[:1]
    agent = ANSAgent(cfg)
    env = SensorsOnlyEnv(ImageNavEnv(episodes=eps, depth_sensor=True), agent.sensors)
    obs = env.reset(seed=0, options={"episode_index": 0})
    agent.reset(0, Forbidden())  # a handle that raises: only an oracle would touch it
    for _ in range(steps):
        obs, term = env.step(agent.act(obs))
        if term:
            break
    return agent


def test_the_non_oracle_agent_runs_on_its_sensors_alone():
    agent = _sensor_rollout(AgentConfig(mapper="depth", pose="odometry", perception="none"))
    assert agent.map.explored.sum() > 500 and agent.step_i == 60
    assert not hasattr(agent, "env")


def test_the_default_navigator_runs_without_depth_and_without_ground_truth():
    # learned mapper, corrected pose, shipped DEBiT: the observations hold rgb, the goal and odometry only, and
    # the handle raises on any use
    agent = _sensor_rollout(AgentConfig(), steps=40)
    assert agent.sensors == ("rgb", "imagegoal", "pose")
    assert agent.map.explored.sum() > 200 and agent.step_i == 40


@pytest.mark.parametrize(
    "cfg",
    [
        AgentConfig(mapper="gt", perception="none"),
        AgentConfig(pose="gt", perception="none"),
        AgentConfig(perception="oracle"),
    ],
)
def test_an_oracle_component_uses_the_handle(cfg):
    # the same harness catches privileged access, so the test above can fail
    with pytest.raises(AssertionError, match="privileged access"):
        _sensor_rollout(cfg, steps=3)


def test_an_oracle_without_a_handle_is_refused():
    agent = ANSAgent(AgentConfig(mapper="gt"))
    with pytest.raises(ValueError, match="mapper 'gt' is an oracle"):
        agent.reset(0, None)


def test_map_grows_around_an_agent_that_walks_far(tmp_path):
    """A 30 m corridor: the map starts at 24 m around the start and must grow; what it holds stays
    registered where the walls really are (true pose, depth mapper)."""
    scene = box_room(width=30.0, depth=3.0, scene_id="test:corridor")
    from ans_debit.sim.episodes import Episode

    ep = Episode(
        "c0",
        "test:corridor",
        [1.0, 0.0, 1.5],
        [0.0, -0.7071068, 0.0, 0.7071068],
        [28.5, 0.0, 1.5],
        [0.0, 0.0, 0.0, 1.0],
        27.5,
    )
    from ans_debit.sim import scenes

    scenes._CACHE[("test:corridor", "y", 1.0, None, None)] = scene
    try:
        # no actuation noise: the test is about the map growing as the agent walks far, with the true pose
        env = ImageNavEnv(episodes=[ep], depth_sensor=True, odometry=OdometryConfig(model="none"))
        agent = ANSAgent(AgentConfig(mapper="depth", pose="gt", perception="none"))
        obs, _ = env.reset(seed=0, options={"episode_index": 0})
        agent.reset(0, EnvPrivileged(env))
        start_shape = agent.map.spec.shape
        for _ in range(400):
            obs, _, term, _, info = env.step(agent.act({k: obs[k] for k in agent.sensors}))
        assert start_shape == (480, 480)
        assert agent.map.spec.rows > 480  # it grew along the corridor: -Z in the episode frame (the start heading)
        assert info["agent_pose"][0] > 14.0  # the agent went farther than the initial map's half width
        # every mapped obstacle cell lies near a real wall or obstacle of the corridor
        m = agent.map
        rr, cc = np.nonzero(m.obstacle > 0.5)
        from mapping.frames import Pose2D, from_episode_frame

        x, z = m.spec.cell_to_world(rr, cc)
        wx, wz, _ = from_episode_frame(env.start_pose, Pose2D(x, z, 0.0))
        near_wall = (wx < 0.15) | (wx > 29.85) | (wz < 0.15) | (wz > 2.85)
        assert len(rr) > 200 and near_wall.mean() > 0.98
    finally:
        scenes._CACHE.pop(("test:corridor", "y", 1.0, None, None), None)


def test_help_lists_the_registered_components(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = capsys.readouterr().out
    for kind in KINDS:
        for name, comp in REGISTRY[kind].items():
            assert f"{name}: {comp.help.split()[0]}" in " ".join(out.split())


def test_mapping_imports_without_torch():
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import mapping.frames, mapping.projection, mapping.global_map, planning.fmm, planning.frontier\n"
        "import ans_debit.sim.navgrid, ans_debit.sim.scene\n"
        "print('torch' in sys.modules and sys.modules['torch'] is not None)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0 and p.stdout.strip() == "False", p.stderr


def test_no_import_cycles():
    mods = modules_of(ROOT)
    graph = {m: {i for i in imports_of(f, m) if i in mods and i != m} for m, f in mods.items()}
    # packages' __init__ importing their own modules is not a cycle worth reporting
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if m.startswith(n + ".") or n.startswith(m + "."):
                continue
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(n) :] + [n]))
            if n not in state:
                dfs(n)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            dfs(m)


def test_every_module_belongs_to_a_wing_and_imports_only_the_wings_below_it():
    mods = modules_of(ROOT)
    assert [m for m in mods if wing_of(m) is None and m != "ans_debit"] == []
    assert wrong_way_imports(ROOT) == []


@pytest.fixture(scope="module")
def source_copy(tmp_path_factory):
    """The project's packages copied once for the planting tests (each restores the file it planted in)."""
    import shutil

    root = tmp_path_factory.mktemp("source")
    for pkg in ("ans_debit", "mapping", "planning", "perception", "viz"):
        shutil.copytree(ROOT / pkg, root / pkg, ignore=shutil.ignore_patterns("*.pyc", "weights", "data"))
    assert wrong_way_imports(root) == []
    return root


@pytest.mark.parametrize(
    "where, line",
    [
        ("ans_debit/agent/oracle.py", "from ..runs.runner import run"),
        ("ans_debit/sim/motion.py", "from ..agent import components"),
        ("ans_debit/training/pairs.py", "from ..runs.config import RunConfig"),
        ("ans_debit/base/rundir.py", "import ans_debit.sim.scenes"),
        ("viz/recorder.py", "from ans_debit.runs import runner"),
        ("perception/blocks.py", "from mapping.frames import Pose2D"),
        ("ans_debit/runs/metrics.py", "from ..training.pairs import PoolConfig"),
        ("ans_debit/sim/navgrid.py", "if TYPE_CHECKING:\n    from .scene import Scene"),
    ],
)
def test_the_import_order_check_catches_a_planted_wrong_way_import(source_copy, where, line):
    f = source_copy / where
    original = f.read_text()
    try:
        f.write_text(original + "\n\n" + line + "\n")
        found = wrong_way_imports(source_copy)
    finally:
        f.write_text(original)
    module = where.removesuffix(".py").replace("/", ".")
    assert found and all(x.startswith(module + " ") for x in found), found
