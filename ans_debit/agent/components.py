"""The navigator's plug-in components and its configuration: one registry from name to factory.

Four kinds of component make the ANS + DEBiT navigator (``ans_debit.agent.navigator``):

==========  ====================================================  ==========================================
kind        contract                                              registered
==========  ====================================================  ==========================================
mapper      ``project(obs) -> EgoMap``, ``register(map, ego,      ``learned`` (RGB only), ``depth`` (project
            pose)``: one observation into the global map          the depth sensor), ``gt`` (oracle)
pose        ``__call__(obs) -> Pose2D`` in the episode frame;     ``corrected`` (odometry + matching),
            optionally ``correct(pose, ego, map, res)``           ``odometry`` (the pose sensor), ``gt``
perception  ``reset(goal_rgb)``, ``__call__(obs) -> RPEV``        ``oracle`` (simulator labels), ``none``,
                                                                  ``matching`` (features), ``debit``
policy      ``__call__(obstacle, explored, cell) -> cell|None``;  ``frontier``, ``learned`` (ANS's PPO
            optionally ``observe(map, pose)`` before each call    policy, ``planning.learned``)
==========  ====================================================  ==========================================

``REGISTRY[kind][name]`` is a ``Component``: its factory, the ``AgentConfig`` field that holds its settings
(its config type), the observation keys it reads beyond ``rgb``, ``imagegoal`` and ``pose`` (``depth``:
the agent then declares a depth sensor), and whether it is an oracle. Oracles, and only they, are named
``gt`` or ``oracle``; only they receive the privileged handle (``ans_debit.sim.privileged``). The command
line's ``--mapper/--pose/--perception/--policy`` choices, their help and the errors for unknown names
come from here, so a new component is one registration (an entry here and, if it has settings, its config
field in ``AgentConfig``, ``ans_debit.agent.config``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mapping.frames import Pose2D
from mapping.global_map import GlobalMap
from mapping.pose_correction import CorrectedPose
from mapping.projection import EgoMap, MapperConfig, project_depth
from perception.matching import MatchingConfig
from perception.types import RPEV
from planning.frontier import FrontierPolicy

from ..sim.camera import CameraConfig
from .config import AgentConfig, DebitPerceptionConfig, LearnedMapperSettings, OraclePerceptionConfig

BASE_SENSORS = ("rgb", "imagegoal", "pose")
"""What every agent observes: its camera, the goal image and the odometry reading."""

KINDS = ("mapper", "pose", "perception", "policy")
AGENT_KINDS = ("ans", "shortest-path")
"""``ans`` is the navigator; ``shortest-path`` the privileged oracle agent (``ans_debit.agent.oracle``)."""


# --------------------------------------------------------------------------------------- components
class BuildContext(NamedTuple):
    """What a factory may use: the agent's camera (its sensor spec), the global map's cell size, a seeded
    generator, and the privileged handle (None unless the component is an oracle)."""

    camera: CameraConfig
    map_resolution_m: float
    rng: np.random.Generator
    privileged: object | None


class DepthMapper:
    """Projects the depth sensor (``mapping.projection``) and registers the patch (max aggregation)."""

    def __init__(self, config: MapperConfig, camera: CameraConfig):
        self.config, self.camera = config, camera

    def project(self, obs: dict) -> EgoMap:
        return project_depth(
            obs["depth"], self.camera.hfov_deg, self.camera.height_m, self.config, math.radians(self.camera.pitch_deg)
        )

    @property
    def resolution_m(self) -> float:
        """Cell side of the egocentric patches (metres)."""
        return self.config.resolution_m

    def register(self, gmap: GlobalMap, ego: EgoMap, pose: Pose2D) -> EgoMap:
        gmap.register(ego, pose, self.resolution_m)
        return ego

    def update(self, gmap: GlobalMap, obs: dict, pose: Pose2D) -> EgoMap:
        return self.register(gmap, self.project(obs), pose)


_MAPPERS: dict = {}


def learned_mapper_model(path: str | None):
    """The learned mapper of a checkpoint (None: the shipped one), loaded once per process."""
    from mapping.checkpoints import WEIGHTS, load_mapper, resolve

    key = str(resolve(path, WEIGHTS / "mapper.safetensors").resolve())
    if key not in _MAPPERS:
        _MAPPERS.clear()
        _MAPPERS[key] = load_mapper(key)
    return _MAPPERS[key]


class LearnedMapper(DepthMapper):
    """The depth-free mapper: the egocentric patch predicted from the RGB frame alone (``mapping.learned``),
    registered like the depth projection. It refuses a camera other than the one it was trained for."""

    overlaps_perception = True
    """A network per step: worth running beside the detector's thread (``AgentConfig.parallel_perception``)."""

    def __init__(self, config: LearnedMapperSettings, camera: CameraConfig):
        import torch

        if config.threads:
            torch.set_num_threads(config.threads)
        self.model = learned_mapper_model(config.checkpoint)
        mc = self.model.config
        want = (mc.camera.width_px, mc.camera.height_px, mc.camera.hfov_deg, mc.camera.height_m, mc.camera.pitch_deg)
        have = (camera.width_px, camera.height_px, camera.hfov_deg, camera.height_m, camera.pitch_deg)
        if tuple(map(float, want)) != tuple(map(float, have)):
            raise ValueError(
                f"the learned mapper was trained for a {want[0]}x{want[1]} camera, HFOV {want[2]}, {want[3]} m high, "
                f"pitch {want[4]}; this camera is {have[0]}x{have[1]}, HFOV {have[2]}, {have[3]} m, pitch {have[4]} "
                "(train one for it: ans-debit train mapper)"
            )
        self.config, self.camera = mc.projection, camera
        self.obstacle_threshold = config.obstacle_threshold  # None: the model's own level
        self.seconds, self.calls = 0.0, 0

    def project(self, obs: dict) -> EgoMap:
        t0 = time.perf_counter()
        ego = self.model.predict(obs["rgb"], self.obstacle_threshold)
        self.seconds += time.perf_counter() - t0
        self.calls += 1
        return ego


class GTMapper(DepthMapper):
    """Oracle: explored space from the depth projection, the obstacle channel from the scene's true map."""

    def __init__(self, config: MapperConfig, camera: CameraConfig, privileged):
        super().__init__(config, camera)
        self.privileged = privileged
        self._spec = None
        self._truth = None

    def register(self, gmap: GlobalMap, ego: EgoMap, pose: Pose2D) -> EgoMap:
        ego = super().register(gmap, ego, pose)
        if gmap.spec != self._spec:  # the map grew: resample the truth once
            self._spec, self._truth = gmap.spec, self.privileged.obstacle_map(gmap.spec)
        gmap.data[0] = self._truth
        return ego


class OdometryPose:
    """The pose sensor's reading (episode frame; noisy unless ``env.odometry.noise_level`` is 0)."""

    def __call__(self, obs: dict) -> Pose2D:
        p = obs["pose"]
        return Pose2D(float(p[0]), float(p[1]), float(p[2]))


class GTPose:
    """Oracle: the true pose in the episode frame."""

    def __init__(self, privileged):
        self.privileged = privileged

    def __call__(self, obs: dict) -> Pose2D:
        return self.privileged.true_pose()


class OraclePerception:
    """Oracle: (t, R, v) from the simulator's labels, with optional noise (``OraclePerceptionConfig``)."""

    def __init__(self, config: OraclePerceptionConfig, privileged, rng: np.random.Generator):
        self.noise, self.privileged, self.rng = config.noise, privileged, rng
        self.profile = None
        if config.profile:
            from .noise_profile import ProfileNoise, read_profile

            self.profile = ProfileNoise(read_profile(config.profile), config.profile_scale, rng)
        self.view_m, self.view_deg = config.profile_view_m, config.profile_view_deg
        self.view_seed = int(rng.integers(2**32))

    def reset(self, goal_rgb: np.ndarray, goal_camera: np.ndarray | None = None) -> None:
        pass

    def __call__(self, obs: dict) -> RPEV:
        lab = self.privileged.goal_labels()
        t, v = np.array(lab.t, float), float(lab.v)
        if self.profile is not None:
            key = None
            if self.view_m > 0 and self.view_deg > 0:  # the view's cell: the same errors from the same view
                p = self.privileged.true_pose()
                yaw = math.degrees(p.yaw) % 360.0
                cell = (math.floor(p.x / self.view_m), math.floor(p.z / self.view_m), int(yaw // self.view_deg))
                key = (self.view_seed, *cell)
            t, R, v = self.profile(t, lab.R, v, key=key)
            return RPEV(t, R, v)
        if self.noise > 0:
            t += self.rng.normal(0.0, 0.1 * self.noise * (1 + np.linalg.norm(t) / 2), 3)
            v = float(v + self.rng.normal(0.0, 0.1 * self.noise))
        return RPEV(t, np.asarray(lab.R, float), v)


class NoPerception:
    """A goal detector that never sees the goal (v = 0): the agent only explores (a lower bound, and
    exploration runs)."""

    def reset(self, goal_rgb: np.ndarray, goal_camera: np.ndarray | None = None) -> None:
        pass

    def __call__(self, obs: dict) -> RPEV:
        return RPEV(np.zeros(3), np.eye(3), 0.0)


class MatchingPerception:
    """Feature matching against the goal image (``perception.matching``); metric t from the depth sensor."""

    def __init__(self, config: MatchingConfig, camera: CameraConfig):
        from perception.matching import FeatureMatcher

        self.matcher = FeatureMatcher(config, camera.hfov_deg)

    def reset(self, goal_rgb: np.ndarray, goal_camera: np.ndarray | None = None) -> None:
        """The goal image, and (Instance-ImageNav) its camera's spec: the goal's intrinsics use its FOV."""
        self.matcher.set_goal(goal_rgb, None if goal_camera is None else float(goal_camera[0]))

    def __call__(self, obs: dict) -> RPEV:
        r = self.matcher(obs["rgb"], obs.get("depth"))
        return RPEV(r.t, r.R, r.v, r.object_t)


_MODELS: dict = {}


def debit_model(path: str | None):
    """The model of a checkpoint (None: the shipped encoder), loaded once per process; the two used last are
    kept (the detector and its ``verify_checkpoint``)."""
    from perception.checkpoints import load, resolve

    key = str(resolve(path).resolve())
    model = _MODELS.pop(key, None)
    if model is None:
        model = load(key).eval()
    _MODELS[key] = model  # (the newest last)
    while len(_MODELS) > 2:
        del _MODELS[next(iter(_MODELS))]
    return model


class DebitPerception:
    """The DEBiT binocular encoder with its RPEV head; the goal image is encoded once per episode and its
    tokens reused at every step. ``attention`` holds the last decoder layer's cross-attention (49 x 49,
    mean over heads) of the last step, for the recording."""

    parallel_safe = True
    """It reads only ``obs["rgb"]`` and its own state, draws no random numbers: the agent may call it in a
    second thread (``AgentConfig.parallel_perception``)."""

    def __init__(self, config: DebitPerceptionConfig):
        import torch

        if config.threads:
            torch.set_num_threads(config.threads)
        self.model = debit_model(config.checkpoint)
        self.model.last_cross_attention(True)
        self.calibrate = None
        """t -> t mapped through the range calibration (loaded once), or None."""
        if config.range_calibration:
            from functools import partial

            from perception.calibration import apply, load

            self.calibrate = partial(apply, cal=load(config.range_calibration))
        self.cache_goal = config.cache_goal
        self.goal = None
        self.verifier = None if config.verify_checkpoint is None else debit_model(config.verify_checkpoint)
        """The encoder of ``verify_checkpoint`` (the look before STOP's judge), or None."""
        self._verify_goal_img = None
        self._verify_goal = None
        self.verify_calls = 0
        self.attention = None
        self.seconds, self.calls = 0.0, 0
        """Time spent in the encoder at steps (``__call__``) and their number, for ``bench agent``."""

    def reset(self, goal_rgb: np.ndarray, goal_camera: np.ndarray | None = None) -> None:
        import torch

        from perception.model import Binocular

        img = Binocular.preprocess(torch.from_numpy(goal_rgb[None]))
        with torch.no_grad():
            self.goal = self.model.goal_memory(img) if self.cache_goal else img
        self._verify_goal_img, self._verify_goal = img, None  # encoded by the verifier at its first look

    def verify(self, obs: dict) -> RPEV | None:
        """The ``verify_checkpoint`` encoder's prediction for this observation (None without one); no range
        calibration (that belongs to the main checkpoint)."""
        if self.verifier is None:
            return None
        import torch

        from perception.model import Binocular

        with torch.no_grad():
            if self._verify_goal is None:
                img = self._verify_goal_img
                self._verify_goal = self.verifier.goal_memory(img) if self.cache_goal else img
            r = self.verifier.rpev(Binocular.preprocess(torch.from_numpy(obs["rgb"][None])), self._verify_goal)
        self.verify_calls += 1
        return RPEV(r.t[0].numpy().astype(float), r.R[0].numpy().astype(float), float(r.v[0]))

    def __call__(self, obs: dict) -> RPEV:
        import torch

        from perception.model import Binocular

        t0 = time.perf_counter()
        with torch.no_grad():
            r = self.model.rpev(Binocular.preprocess(torch.from_numpy(obs["rgb"][None])), self.goal)
        return self.result(r, self.model.attention_map(), time.perf_counter() - t0)

    def result(self, r, att, seconds: float) -> RPEV:
        """The step's prediction from the model's output ``r`` (one row) and attention ``att`` (or None), which
        took ``seconds`` (a lockstep batch, ``ans_debit.runs.batching``, hands each agent its row here)."""
        self.seconds += seconds
        self.calls += 1
        self.attention = None if att is None else att[0].numpy()
        t = r.t[0].numpy().astype(float)
        if self.calibrate is not None:
            t = self.calibrate(t)
        return RPEV(t, r.R[0].numpy().astype(float), float(r.v[0]))


_POLICIES: dict = {}


def load_global_policy(path=None):
    """The learned global policy of a checkpoint (None: the shipped one; a training run's directory: its
    ``model.safetensors``); ``CheckpointError`` with one line for anything unusable."""
    from mapping.checkpoints import load_model, resolve
    from planning.learned import KIND, SHIPPED, PolicyNet
    from planning.policy_config import PolicyNetConfig

    return load_model(resolve(path, SHIPPED), KIND, PolicyNetConfig, PolicyNet)


def global_policy_model(path: str | None):
    """``load_global_policy``, once per process and checkpoint."""
    key = str(path or "")
    if key not in _POLICIES:
        _POLICIES.clear()
        _POLICIES[key] = load_global_policy(path)
    return _POLICIES[key]


def _learned_policy(config, resolution_m: float, rng):
    from planning.learned import LearnedPolicy

    return LearnedPolicy(global_policy_model(config.checkpoint), config, resolution_m, rng)


def _with_threads(threads: int, factory, *args):
    """``factory(*args)`` after setting torch's thread count (0: leave it) for the networks it runs."""
    if threads:
        import torch

        torch.set_num_threads(threads)
    return factory(*args)


@dataclass(frozen=True)
class Component:
    """A registered component: ``factory(section, ctx)`` builds it for one episode; ``section`` is the
    ``AgentConfig`` field named ``config_field`` (None when the component has no settings)."""

    factory: Callable[[object, BuildContext], object]
    help: str
    config_field: str | None = None
    sensors: tuple[str, ...] = ()
    oracle: bool = False


REGISTRY: dict[str, dict[str, Component]] = {
    "mapper": {
        "depth": Component(
            lambda c, ctx: DepthMapper(c, ctx.camera),
            "project the depth sensor into the map",
            "projection",
            sensors=("depth",),
        ),
        "learned": Component(
            lambda c, ctx: LearnedMapper(c, ctx.camera),
            "the depth-free mapper: the patch predicted from RGB alone (the shipped one, or agent.learned.checkpoint)",
            "learned",
        ),
        "gt": Component(
            lambda c, ctx: GTMapper(c, ctx.camera, ctx.privileged),
            "oracle: the scene's true obstacles (explored from the depth projection)",
            "projection",
            sensors=("depth",),
            oracle=True,
        ),
    },
    "pose": {
        "corrected": Component(
            lambda c, ctx: _with_threads(c.threads, CorrectedPose, c),
            "odometry corrected by matching each patch against the map (mapping.pose_correction)",
            "correction",
        ),
        "odometry": Component(lambda c, ctx: OdometryPose(), "the odometry sensor (noisy)"),
        "gt": Component(lambda c, ctx: GTPose(ctx.privileged), "oracle: the true pose", oracle=True),
    },
    "perception": {
        "oracle": Component(
            lambda c, ctx: OraclePerception(c, ctx.privileged, ctx.rng),
            "oracle: the simulator's relative pose and visibility labels",
            "oracle",
            oracle=True,
        ),
        "none": Component(lambda c, ctx: NoPerception(), "never sees the goal (v = 0): exploration only"),
        "matching": Component(
            lambda c, ctx: MatchingPerception(c, ctx.camera),
            "feature matching (SIFT, ratio test, RANSAC) against the goal image; metric t from depth",
            "matching",
            sensors=("depth",),
        ),
        "debit": Component(
            lambda c, ctx: DebitPerception(c),
            "the DEBiT binocular encoder and its RPEV head (the shipped one, or --checkpoint FILE)",
            "debit",
        ),
    },
    "policy": {
        "frontier": Component(
            lambda c, ctx: FrontierPolicy(c, ctx.map_resolution_m),
            "nearest large frontier (utility = size / (1 + distance / scale))",
            "frontier",
        ),
        "learned": Component(
            lambda c, ctx: _learned_policy(c, ctx.map_resolution_m, ctx.rng),
            "ANS's learned global policy (PPO on the map-level environment; the shipped one, or "
            "agent.policy_net.checkpoint)",
            "policy_net",
        ),
    },
}


def choices_help(kind: str) -> str:
    """'depth (project ...), gt (oracle: ...)' for ``--help``."""
    return "; ".join(f"{n}: {c.help}" for n, c in REGISTRY[kind].items())


def check_name(kind: str, name: str, flag: str | None = None) -> Component:
    """The registered component ``name`` of ``kind``; a ``ValueError`` naming the choices otherwise."""
    if name not in REGISTRY[kind]:
        where = f"--{flag or kind} / agent.{kind}"
        raise ValueError(f"unknown {kind} '{name}' ({where}); choose one of {', '.join(REGISTRY[kind])}")
    return REGISTRY[kind][name]


def sensors_of(config: AgentConfig) -> tuple[str, ...]:
    """Observation keys the agent configured by ``config`` reads."""
    extra: list[str] = []
    for kind in KINDS:
        for s in check_name(kind, getattr(config, kind)).sensors:
            if s not in extra:
                extra.append(s)
    return BASE_SENSORS + tuple(extra)


def build(kind: str, config: AgentConfig, ctx: BuildContext):
    """Build the configured component of ``kind``; only an oracle gets ``ctx.privileged``."""
    name = getattr(config, kind)
    comp = check_name(kind, name)
    if comp.oracle and ctx.privileged is None:
        raise ValueError(
            f"{kind} '{name}' is an oracle: it needs the privileged handle, which this agent was not given"
        )
    section = getattr(config, comp.config_field) if comp.config_field else None
    return comp.factory(section, ctx if comp.oracle else ctx._replace(privileged=None))


def is_oracle_config(config: AgentConfig) -> bool:
    """Whether any configured component (or the agent itself) reads privileged state."""
    return (
        config.kind != "ans"
        or config.instance.object == "gt"
        or any(check_name(k, getattr(config, k)).oracle for k in KINDS)
    )
