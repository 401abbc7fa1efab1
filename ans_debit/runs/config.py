"""The complete run configuration (``config.json``): everything that decides a run's results.

``RunConfig`` nests the agent (``agent.*``: its kind, components, switch, planner, frontier, projection,
map), the environment (``env.*``: camera, motion, actuation and odometry noise, success distance, step cap), the
episode selection (``episodes.*``) and the seed. Defaults are declared once, in these dataclasses; the
command line reads them from here (its shortcut flags and ``--set dotted.key=value`` are overrides).

Some ``episodes.*`` fields are not set by the user but recorded by the runner when it resolves the
selection (``RESOLVED_KEYS``): how many episodes the set holds, how many were run, and content hashes of
the whole set and of the episodes selected, so a ``--resume`` against a changed episode file is refused
even when its path is the same.

``check(cfg)`` validates every field: the numeric ranges in ``RANGES`` (every numeric leaf has one; a
test checks), the choices of the string fields, and a few relations between fields.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mapping.global_map import FUSIONS

from ..agent.components import AGENT_KINDS, KINDS, check_name
from ..agent.config import AgentConfig
from ..agent.goal_object import OBJECT_ESTIMATORS
from ..base.configtools import ConfigError, get_value, leaves
from ..sim.camera import CameraConfig
from ..sim.motion import NOISE_MODELS, MotionConfig, OdometryConfig

TASKS = ("imagenav", "instance_imagenav")
SPLITS = ("val", "test", "train")
CONFIG_VERSION = 3


@dataclass(frozen=True)
class EnvConfig:
    """The simulated robot and task (``env.*``)."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    success_distance_m: float = 1.0
    """STOP within this geodesic distance of the goal is a success (metres)."""
    max_steps: int = 1000
    """Episode step cap."""
    mipmaps: bool = False
    """Render minified textures from box-filtered mip levels (``ans_debit.sim.render``; docs/sweeps.md, "The
    renderer"): distant walls and floors without the nearest-texel shimmer. Off: the images the
    shipped mapper and encoder were trained on (mipmaps change about half the pixels of a view)."""


@dataclass(frozen=True)
class EpisodesConfig:
    """Which episodes run (``episodes.*``)."""

    task: str = "imagenav"
    """imagenav or instance_imagenav."""
    split: str | None = "val"
    """A shipped split (val, test) or train (drawn on the fly); ignored when ``file`` is given."""
    file: str | None = None
    """A habitat episode file instead of a split."""
    num_episodes: int | None = None
    """How many to run (None: the whole set). A prefix of the set in stratified order: round robin over
    difficulty bins and scenes, so a few episodes cover every bin."""
    scenes_dir: str | None = None
    """Where the mesh files named by an episode file live."""
    up: str = "y"
    """Up axis of those meshes (y or z)."""
    scale: float = 1.0
    """Scale of those meshes: their units times this are metres."""
    ids: str | None = None
    """Only these episodes of the selection (comma-separated episode ids, ``--episode-ids``), each with the
    index, and so the seed, it has in the whole selection: a chosen episode re-runs as in the full run."""
    geodesic_tolerance_m: float = 0.3
    """An episode file's geodesic_distance may differ from the one recomputed on the scene by this much
    (metres)..."""
    geodesic_tolerance_rel: float = 0.1
    """...or by this fraction of it, whichever is larger; beyond that the episode is refused."""
    set_size: int | None = None
    """Recorded: episodes in the whole set."""
    count: int | None = None
    """Recorded: episodes actually run."""
    set_sha256: str | None = None
    """Recorded: content hash of the whole episode set."""
    selected_sha256: str | None = None
    """Recorded: content hash of the selected episodes, in run order."""


@dataclass(frozen=True)
class RunConfig:
    """A run: agent, environment, episodes and seed (``config.json``)."""

    seed: int = 0
    """Every episode's randomness comes from (seed, episode index) alone."""
    agent: AgentConfig = field(default_factory=AgentConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    episodes: EpisodesConfig = field(default_factory=EpisodesConfig)
    version: int = CONFIG_VERSION
    """Config format version."""


RESOLVED_KEYS = (
    "episodes.set_size",
    "episodes.count",
    "episodes.set_sha256",
    "episodes.selected_sha256",
    "agent.debit.checkpoint_sha256",
    "agent.debit.range_calibration_sha256",
    "agent.debit.verify_checkpoint_sha256",
    "agent.learned.checkpoint_sha256",
    "agent.oracle.profile_sha256",
    "agent.correction.estimator_sha256",
    "agent.policy_net.checkpoint_sha256",
)
"""Recorded by the runner, refused by ``--set``."""

ADDED_KEYS: dict[str, object] = {
    "env.mipmaps": False,
    "agent.debit.range_calibration": None,
    "agent.debit.range_calibration_sha256": None,
    "agent.map.fusion": "max",
    "agent.map.hit": 1.0,
    "agent.map.miss": 0.5,
    "agent.map.clip": 4.0,
    "agent.learned.obstacle_threshold": None,
    "agent.instance.object": "axis",
    "agent.instance.max_range_m": 3.0,
    "agent.instance.goal_radius_m": 0.25,
    "agent.instance.confirm_range_m": 3.0,
    "agent.instance.look_down_below_deg": -90.0,
    "agent.instance.look_step_deg": 30.0,
    "agent.matching.centre_matches": 5,
    "agent.planner.approach_unreachable": False,
    "agent.correction.threads": 1,
    "episodes.scale": 1.0,
    "episodes.ids": None,
    "agent.map.bump_memory": False,
    "agent.switch.confirm_votes": 0,
    "agent.switch.confirm_facing_deg": None,
    "agent.policy_net.checkpoint": None,
    "agent.policy_net.blacklist_radius_cells": 12,
    "agent.policy_net.threads": 0,
    "agent.policy_net.checkpoint_sha256": None,
    "agent.policy_net.sample": False,
    "agent.planner.narrow_retry": False,
    "agent.look_every_m": None,
    "agent.look_min_new_m2": 0.0,
    "agent.look_until_step": None,
    "agent.look_within_m": None,
    "agent.frontier.start_distance_scale_m": None,
    "agent.planner.no_reverse_turn": False,
    "agent.planner.probe_cells": 0,
    "agent.planner.keep_collisions_unreachable": False,
    "agent.revisit_again": False,
    "agent.switch.approach_max_steps": 0,
    "agent.switch.reach_nearest_m": None,
    "agent.switch.confirm_approach": False,
    "agent.switch.probe_max_steps": 0,
    "agent.switch.reject_for_steps": 0,
    "agent.debit.verify_checkpoint": None,
    "agent.debit.verify_checkpoint_sha256": None,
    "agent.debit.verify_rule": "replace",
}
"""Settings added to this config version after run directories were written without them, and the value
those runs went with: ``--resume`` of such a run accepts their absence while the value is that one. (The
``agent.instance`` section acts only on Instance-ImageNav: an ImageNav run resumes under its defaults, and an
Instance-ImageNav run written before it went to the goal camera, ``camera``, which ``runner`` checks.)"""


def with_added_keys(data: dict) -> dict:
    """A config's JSON form (a run's config.json) with the settings added since it was written
    (``ADDED_KEYS``) filled in with the values that run went with, so that ``--config`` of an older run
    means what it meant; an Instance-ImageNav run written before ``agent.instance`` sought the goal camera."""
    import copy

    out = copy.deepcopy(data)
    if not isinstance(out, dict):
        return out
    old_iin = out.get("episodes", {}).get("task") == "instance_imagenav" and "instance" not in out.get("agent", {})
    for key, value in ADDED_KEYS.items():
        *parents, leaf = key.split(".")
        node = out
        for p in parents:
            if not isinstance(node.get(p, {}), dict):
                break
            node = node.setdefault(p, {})
        else:
            if leaf not in node:
                node[leaf] = "camera" if old_iin and key == "agent.instance.object" else value
    return out


INF = math.inf
# dotted key -> (low, high, low inclusive, high inclusive); every numeric leaf of RunConfig is listed
RANGES: dict[str, tuple[float, float, bool, bool]] = {
    "seed": (0, 2**63 - 1, True, True),
    "version": (CONFIG_VERSION, CONFIG_VERSION, True, True),
    "agent.global_every_steps": (1, 10_000, True, True),
    "agent.look_every_m": (0, INF, False, False),
    "agent.look_min_new_m2": (0, INF, True, False),
    "agent.look_until_step": (0, 10_000_000, True, True),
    "agent.look_within_m": (0, INF, True, False),
    "agent.frontier.start_distance_scale_m": (0, INF, False, False),
    "agent.turn_angle_deg": (0, 180, False, True),
    "agent.switch.threshold": (0, 1, True, True),
    "agent.switch.release_ratio": (0, 1, False, True),
    "agent.switch.gate_m": (0, INF, False, False),
    "agent.switch.stop_distance_m": (0, 10, False, True),
    "agent.instance.max_range_m": (0, 50, False, True),
    "agent.instance.goal_radius_m": (0, 5, False, True),
    "agent.instance.confirm_range_m": (0, 50, True, True),
    "agent.instance.look_down_below_deg": (-90, 90, True, True),
    "agent.instance.look_step_deg": (0, 90, False, True),
    "agent.switch.unreachable_steps": (1, 100_000, True, True),
    "agent.switch.stale_steps": (1, 100_000, True, True),
    "agent.switch.stale_radius_m": (0, INF, True, False),
    "agent.switch.evidence_level": (0, INF, False, False),
    "agent.switch.evidence_release": (0, 1, True, True),
    "agent.switch.evidence_sigma_m": (0, INF, False, False),
    "agent.switch.evidence_sigma_per_m": (0, INF, True, False),
    "agent.switch.evidence_miss": (0, 1, True, True),
    "agent.switch.confirm_distance_m": (0, INF, False, False),
    "agent.switch.confirm_max_turns": (0, 1000, True, True),
    "agent.switch.confirm_max_refines": (0, 1000, True, True),
    "agent.switch.confirm_votes": (0, 1000, True, True),
    "agent.switch.probe_max_steps": (0, 100_000, True, True),
    "agent.switch.reject_for_steps": (0, 10_000_000, True, True),
    "agent.switch.approach_max_steps": (0, 100_000, True, True),
    "agent.switch.reach_nearest_m": (0, 10, True, True),
    "agent.switch.confirm_facing_deg": (0, 180, True, True),
    "agent.switch.confirm_ratio": (0, 1, True, True),
    "agent.switch.reject_radius_m": (0, INF, True, False),
    "agent.planner.step_size_cells": (1, 1000, True, True),
    "agent.planner.dilation_cells": (0, 50, True, True),
    "agent.planner.min_dilation_cells": (0, 50, True, True),
    "agent.planner.goal_radius_cells": (0, 100, True, True),
    "agent.planner.probe_cells": (0, 1000, True, True),
    "agent.planner.collision_threshold_m": (0, 10, True, True),
    "agent.planner.collision_length_cells": (1, 100, True, True),
    "agent.planner.stuck_steps": (1, 100_000, True, True),
    "agent.planner.window_margin_cells": (1, 100_000, True, True),
    "agent.frontier.min_cluster_cells": (1, 100_000, True, True),
    "agent.frontier.distance_scale_m": (0, INF, False, False),
    "agent.frontier.switch_ratio": (1, INF, True, False),
    "agent.frontier.keep_radius_cells": (0, 100_000, True, True),
    "agent.frontier.blacklist_radius_cells": (0, 100_000, True, True),
    "agent.frontier.obstacle_dilation_cells": (0, 50, True, True),
    "agent.policy_net.blacklist_radius_cells": (0, 100_000, True, True),
    "agent.policy_net.threads": (0, 256, True, True),
    "agent.projection.resolution_m": (0, 1, False, True),
    "agent.projection.vision_range_cells": (2, 1024, True, True),
    "agent.projection.obstacle_min_height_m": (0, 10, True, True),
    "agent.projection.obstacle_max_height_m": (0, 10, False, True),
    "agent.projection.max_depth_m": (0, 1000, False, True),
    "agent.learned.threads": (0, 256, True, True),
    "agent.learned.obstacle_threshold": (0, 1, False, False),
    "agent.correction.threads": (0, 256, True, True),
    "agent.correction.search_m": (0, 1, True, True),
    "agent.correction.step_m": (0, 1, False, True),
    "agent.correction.search_deg": (0, 45, True, True),
    "agent.correction.step_deg": (0, 45, False, True),
    "agent.correction.free_weight": (0, 100, True, True),
    "agent.correction.prior_weight": (0, 1e6, True, True),
    "agent.correction.blur_cells": (0, 10, True, True),
    "agent.correction.min_obstacle_cells": (0, 1_000_000, True, True),
    "agent.correction.min_map_cells": (0, 1_000_000, True, True),
    "agent.correction.max_free_cells": (1, 1_000_000, True, True),
    "agent.map.resolution_m": (0, 1, False, True),
    "agent.map.size_m": (1, 1000, True, True),
    "agent.map.grow_margin_m": (0, 1000, True, True),
    "agent.map.grow_step_m": (0, 1000, False, True),
    "agent.map.max_size_m": (1, 10_000, True, True),
    "agent.map.hit": (0, 100, False, True),
    "agent.map.miss": (0, 100, True, True),
    "agent.map.clip": (0, 1000, False, True),
    "agent.oracle.noise": (0, 100, True, True),
    "agent.oracle.profile_scale": (0, 100, True, True),
    "agent.oracle.profile_view_m": (0, INF, True, False),
    "agent.oracle.profile_view_deg": (0, 360, True, True),
    "agent.matching.upsample": (1, 8, True, True),
    "agent.matching.ratio": (0, 1, False, True),
    "agent.matching.ransac_px": (0, 100, False, True),
    "agent.matching.min_inliers": (4, 10_000, True, True),
    "agent.matching.v_scale": (-100, 100, True, True),
    "agent.matching.v_offset": (-100, 100, True, True),
    "agent.matching.prior_distance_m": (0, 100, False, True),
    "agent.matching.patch_px": (1, 1024, True, True),
    "agent.matching.centre_matches": (1, 10_000, True, True),
    "agent.debit.threads": (0, 256, True, True),
    "agent.shortest_path.lookahead_m": (0, 100, False, True),
    "agent.shortest_path.stop_distance_m": (0, 100, False, True),
    "env.camera.width_px": (8, 4096, True, True),
    "env.camera.height_px": (8, 4096, True, True),
    "env.camera.hfov_deg": (1, 179, True, False),
    "env.camera.height_m": (0, 10, False, True),
    "env.camera.pitch_deg": (-90, 90, True, True),
    "env.motion.forward_step_m": (0, 10, False, True),
    "env.motion.turn_angle_deg": (0, 180, False, True),
    "env.motion.tilt_angle_deg": (0, 90, False, True),
    "env.motion.max_tilt_deg": (0, 90, True, True),
    "env.odometry.noise_level": (0, 100, True, True),
    "env.odometry.forward_std_m": (0, 10, True, True),
    "env.odometry.forward_std_per_m": (0, 10, True, True),
    "env.odometry.lateral_std_m": (0, 10, True, True),
    "env.odometry.forward_yaw_std_deg": (0, 180, True, True),
    "env.odometry.turn_pos_std_m": (0, 10, True, True),
    "env.odometry.turn_yaw_std_deg": (0, 180, True, True),
    "env.success_distance_m": (0, 100, False, True),
    "env.max_steps": (1, 1_000_000, True, True),
    "episodes.num_episodes": (1, 10_000_000, True, True),
    "episodes.scale": (0, 1e6, False, True),
    "episodes.geodesic_tolerance_m": (0, INF, True, False),
    "episodes.geodesic_tolerance_rel": (0, INF, True, False),
    "episodes.set_size": (0, INF, True, False),
    "episodes.count": (0, INF, True, False),
}

CHOICES: dict[str, tuple[str, ...]] = {
    "agent.kind": AGENT_KINDS,
    "agent.switch.rule": ("first", "evidence"),
    "agent.debit.verify_rule": ("replace", "either"),
    "agent.instance.object": OBJECT_ESTIMATORS,
    "agent.map.fusion": FUSIONS,
    "agent.matching.detector": ("sift", "orb"),
    "agent.matching.geometry": ("essential", "pnp"),
    "env.odometry.model": NOISE_MODELS,
    "episodes.task": TASKS,
    "episodes.split": SPLITS,
    "episodes.up": ("y", "z"),
}


def _range_text(lo, hi, lo_in, hi_in) -> str:
    def num(v):
        return f"{v:g}" if isinstance(v, float) else str(v)

    if hi == INF:
        return f"must be {'at least' if lo_in else 'greater than'} {num(lo)}"
    return f"is outside {'[' if lo_in else '('}{num(lo)}, {num(hi)}{']' if hi_in else ')'}"


def check(cfg: RunConfig) -> RunConfig:
    """Raise ``ConfigError`` naming the first invalid field; return ``cfg``."""
    for key in leaves(RunConfig):
        v = get_value(cfg, key)
        if v is None:
            continue
        if key in RANGES and not isinstance(v, (bool, str)):
            lo, hi, lo_in, hi_in = RANGES[key]
            ok = (v >= lo if lo_in else v > lo) and (v <= hi if hi_in else v < hi)
            if not ok or (isinstance(v, float) and not math.isfinite(v)):
                raise ConfigError(f"'{key}' = {v} {_range_text(lo, hi, lo_in, hi_in)}")
        if key in CHOICES and v not in CHOICES[key]:
            raise ConfigError(f"'{key}' = '{v}' is not one of {', '.join(CHOICES[key])}")
    for kind in KINDS:
        try:
            check_name(kind, getattr(cfg.agent, kind))
        except ValueError as e:
            raise ConfigError(str(e)) from None
    a, e = cfg.agent, cfg.episodes
    if a.planner.min_dilation_cells > a.planner.dilation_cells:
        raise ConfigError(
            f"'agent.planner.min_dilation_cells' ({a.planner.min_dilation_cells}) is larger than "
            f"'agent.planner.dilation_cells' ({a.planner.dilation_cells})"
        )
    if a.projection.obstacle_min_height_m >= a.projection.obstacle_max_height_m:
        raise ConfigError("'agent.projection.obstacle_min_height_m' must be below 'obstacle_max_height_m'")
    if a.map.max_size_m < a.map.size_m:
        raise ConfigError(f"'agent.map.max_size_m' ({a.map.max_size_m}) is smaller than 'agent.map.size_m'")
    if e.file is None and e.split is None:
        raise ConfigError("no episodes: give a split (--split / episodes.split) or a file (--episodes-file)")
    return cfg
