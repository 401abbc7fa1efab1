"""The navigator's configuration (``AgentConfig``, the ``agent`` section of a run's config): its components'
names and settings, the switch and the look before STOP, Instance-ImageNav, and the confirm ratio each
perception gets by default. The components themselves are ``ans_debit.agent.components``."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from mapping.global_map import MapConfig
from mapping.pose_correction import CorrectionConfig
from mapping.projection import MapperConfig
from perception.matching import MatchingConfig
from planning.fmm import PlannerConfig
from planning.frontier import FrontierConfig
from planning.policy_config import LearnedPolicyConfig

from .oracle import ShortestPathConfig


@dataclass(frozen=True)
class SwitchConfig:
    """The explore -> seek switch (``ans_debit.agent.goal_switch``)."""

    threshold: float = 0.5
    """T: the first estimate with v > T switches to seek."""
    release_ratio: float = 0.8
    """Hysteresis: in seek mode estimates with v > release_ratio * T keep being fused."""
    gate_m: float = 1.5
    """Estimates farther than this from the fused goal count with 0.1 of their weight (metres)."""
    stop_distance_m: float = 0.35
    """STOP when the planner's distance to the fused goal is below this (metres)."""
    unreachable_steps: int = 20
    """Fall back to exploring after this many consecutive plans with the goal unreachable."""
    stale_steps: int = 60
    """...or after this many steps without a supporting estimate..."""
    stale_radius_m: float = 1.0
    """...while standing within this of the fused goal (metres)."""
    rule: str = "first"
    """first: the paper's rule above (the first estimate with v > T switches, estimates are fused by a
    v-weighted mean); evidence: a goal belief on the map (``ans_debit.agent.belief``) that sightings (v > T) add to
    and looks that find nothing take from, sought once its peak reaches ``evidence_level * T``."""
    evidence_level: float = 2.0
    """evidence: the belief's peak that switches to seek, in units of T (about two sightings at v = T)."""
    evidence_release: float = 0.5
    """evidence: back to exploring when the peak falls below this share of the switch level."""
    evidence_sigma_m: float = 0.3
    """evidence: spread of a sighting at zero range (metres)..."""
    evidence_sigma_per_m: float = 0.15
    """...growing by this per metre of predicted range."""
    evidence_miss: float = 0.3
    """evidence: a look multiplies the belief on the cells it sees by 1 - miss * (1 - min(v / T, 1))."""
    confirm_stop: bool = True
    """Look before STOP: on arriving, turn to the goal's believed heading and STOP only if that view gives
    v > T with the goal within ``confirm_distance_m``; otherwise reject the place and explore on. On by
    default: on 56 val episodes it never lowered SR and always cut the wrong STOPs (docs/switch-and-stop.md);
    false is the paper's agent."""
    confirm_distance_m: float = 1.0
    """The predicted distance to the goal camera that confirms a STOP (metres)."""
    confirm_ratio: float | None = None
    """...or, once facing the goal's heading, the best view of the look within ``confirm_distance_m`` gave
    v >= confirm_ratio * T. None (the default): the perception's own (``CONFIRM_RATIOS``): 0.6 for the
    oracle, whose v is the true v* and falls a little under T a step off the goal camera's spot; 1 for a
    detector, where only a view with v > T confirms (DEBiT's weaker views made 3 of its 12 wrong STOPs on 56
    val episodes and found no goal: docs/switch-and-stop.md). The run's config.json records the value used."""
    confirm_facing: bool = True
    """Look before STOP: only a view facing the goal's believed heading (within half a turn; any view once
    ``confirm_max_turns`` are spent, or where no heading is known) confirms a STOP or counts toward
    ``confirm_ratio``; the views on the way may still refine the target. False (the default before
    2026-12-22): any view of the look, the first one on arrival included. On 56 val episodes it took the
    shipped encoder's wrong STOPs from 9 to 4 and its goals from 35 to 38, on the other seeds 16 -> 9 and
    26 -> 29; the oracle on the true map kept 0.964 (docs/switch-and-stop.md)."""
    confirm_facing_deg: float | None = None
    """Look before STOP with ``confirm_facing``: a view within this many degrees of the goal's believed heading
    counts as facing it, on the way there included (the agent still turns until it faces the heading within
    half a turn). None (the default): half a turn (``turn_angle_deg`` / 2). The believed heading is the mean of
    the sightings' predicted goal orientations, often 10-20 degrees off: a view of the goal with v > T a turn
    or two short of it is a view of the goal (docs/generalization.md)."""
    confirm_approach: bool = False
    """Look before STOP: a confirming view that places the goal farther than ``stop_distance_m`` sends the
    agent to that view's estimate first, where it STOPs without another look (at once if the planner finds
    no way there, after at most ``goal_switch.APPROACH_MAX_STEPS`` steps). False (the default): STOP where the
    confirming view was seen. Against the default of 2026-12-25, paired on 338 episodes of eight sets, it won
    one goal and lost one, and cost SPL up to 0.014 (docs/generalization.md)."""
    confirm_max_turns: int = 18
    """At most this many turns to face the goal's heading before judging the view."""
    reject_radius_m: float = 1.0
    """A rejected place: no estimate within this of it counts again (metres)..."""
    reject_for_steps: int = 300
    """...for this many steps after the look rejected it (the ``first`` rule: then sightings of it switch the
    agent back, for another look); 0: for the rest of the episode (the default until 2026-12-25). The look
    rejects goals the agent stands at as well as false places; against 0, paired on 352 episodes of seven
    sets, 300 won 13 goals and lost 1 (on v1 140,000-, chosen on by nothing, 0 and 1 of 84), and left 146
    episodes of the oracle twins as they were (docs/generalization.md)."""
    confirm_max_refines: int = 3
    """Look before STOP: a view that sees the goal (v > T) farther than ``confirm_distance_m`` moves the
    target to that view's estimate (the goal is near, the estimate was off) instead of rejecting the place,
    at most this many times in a row; 0: such a view does not confirm and the place is judged as above."""
    probe_max_steps: int = 0
    """Plans of an episode that probe (``planner.probe_cells``: standing as near as the map lets it come, the
    agent walks into what cuts the target off) that do not count towards ``unreachable_steps``; after these
    a probing plan counts like any unreachable one. 0 (the default): every probing plan counts. The seek-loop
    A/B of docs/generalization.md ran with 60; paired against 0 on 168 episodes it won 2 goals and lost 1."""
    approach_max_steps: int = 0
    """Plans of an episode towards a target the map cuts off that do not count towards
    ``unreachable_steps``, because they get on: the agent comes nearer (straight line, 5 cm) to the target
    than it has been since the seek began, or walks into what closes the way (``planner.probe_cells``).
    After these every unreachable plan counts again. 0: every unreachable plan counts (an approach that is
    still closing in is given up after ``unreachable_steps`` plans)."""
    reach_nearest_m: float | None = None
    """A target the map cuts off counts as reached (the look before STOP judges it, or STOP) where the
    planner finds no reachable cell nearer to it (``PlannerOutput.nearest``) and it lies within this
    straight-line distance (metres; ``confirm_distance_m`` is the look's own reach). None: only within
    ``stop_distance_m``."""
    confirm_votes: int = 0
    """Look before STOP: also STOP once this many views of the look (any heading) placed the goal within
    ``confirm_distance_m`` with v >= ``release_ratio`` x T (views of a goal the agent stands at, each just under
    T); 0: only the views above decide (docs/generalization.md)."""


@dataclass(frozen=True)
class InstanceConfig:
    """Instance-ImageNav (``episodes.task=instance_imagenav``): the navigator seeks the goal object, not the
    goal camera (``ans_debit.agent.goal_object``). ImageNav ignores this section."""

    object: str = "axis"
    """How a sighting places the object: axis (the first mapped obstacle along the goal camera's optical
    axis), keypoints (the matches nearest the goal image's centre, back-projected with depth: detectors that
    measure it, else axis), camera (the goal camera's position, the ImageNav target) or gt (oracle: the true
    footprint)."""
    max_range_m: float = 3.0
    """The farthest along the optical axis the object is looked for (metres)."""
    goal_radius_m: float = 0.25
    """The goal region is the object point's disk of this radius (metres; at least the planner's obstacle
    dilation plus two cells, so that free space touches it); STOP is ``switch.stop_distance_m`` from it."""
    look_down_below_deg: float = -90.0
    """A goal camera pitched below this (degrees; the episode's ``imagegoal_camera``) looks at something low
    that a level camera sees little of: after its first circle the agent turns a second one looking down
    (LOOK_DOWN, a circle, LOOK_UP); the mapper skips the tilted views, the detector's predictions are
    turned into the level frame. -90 (the default) never looks down: at -25 on 28 val episodes (oracle, true
    map and pose) no goal was seen during the tilted circles and it only delayed the steep episodes
    (docs/instance-imagenav.md)."""
    look_step_deg: float = 30.0
    """The agent's belief of one LOOK_UP / LOOK_DOWN step (degrees; the environment's is
    ``env.motion.tilt_angle_deg``)."""
    confirm_range_m: float = 3.0
    """The look before STOP (``switch.confirm_stop``) for an object: a sighting (v > T) made while seeking,
    from within this distance of the object and placing it within ``switch.reject_radius_m`` of the target,
    confirms the target, and the agent STOPs on arrival; otherwise it looks as for ImageNav, facing the
    object. (Close up, an object rarely looks like a goal image taken from 1-2.5 m: the oracle's v* near the
    object is often below the look's test.)"""


@dataclass(frozen=True)
class OraclePerceptionConfig:
    """The oracle goal detector (``--perception oracle``): the simulator's labels, optionally noisy."""

    noise: float = 0.0
    """Noise level: t gets N(0, (0.1 m * level * (1 + |t|/2))^2) per axis, v gets N(0, (0.1 * level)^2)."""
    profile: str | None = None
    """A detector-noise profile (``eval rpev --profile-out``; ``ans_debit.agent.noise_profile``): the labels get
    that detector's measured errors instead of ``noise``."""
    profile_scale: float = 1.0
    """The profile's errors times this (0: none, 1: as measured, 2: twice as large)."""
    profile_view_m: float = 0.5
    """The profile's errors are a function of the view (a real detector wrong about one view is wrong about
    the next): one draw per cell of ``profile_view_m`` metres and ``profile_view_deg`` of heading, the same
    every time the agent looks from there in the episode. 0: a fresh draw every step (independent errors)."""
    profile_view_deg: float = 30.0
    """The heading bin of ``profile_view_m``."""
    profile_sha256: str | None = None
    """Recorded by the runner: the content hash of the profile."""


@dataclass(frozen=True)
class DebitPerceptionConfig:
    """The DEBiT goal detector (``--perception debit``)."""

    checkpoint: str | None = None
    """Checkpoint file (ours: .safetensors with its .json, or a training run's directory; or a CroCo / DEBiT
    release .pth). None: the encoder shipped with ans-debit (``perception/weights/MODEL_CARD.md``)."""
    threads: int = 1
    """torch threads of the encoder (0: torch's default). One keeps every episode bit-identical whatever
    ``--workers`` is (float sums split over threads may round differently) and lets workers use the cores."""
    cache_goal: bool = True
    """Encode the goal image once per episode and reuse its tokens and the decoder's keys and values of them
    (``perception.model.GoalMemory``; False: encode it at every step)."""
    range_calibration: str | None = None
    """A range calibration of this checkpoint (``eval rpev --calibration-out``; ``perception.calibration``):
    the predicted distance to the goal is mapped through it. None: as predicted."""
    checkpoint_sha256: str | None = None
    """Recorded by the runner: the content hash of the checkpoint (and of its JSON config for ours)."""
    verify_checkpoint: str | None = None
    """A second checkpoint (as ``checkpoint``) that judges the look before STOP: while the agent looks, every
    decision of the look (confirm, refine, votes) reads this encoder's (t, R, v) of the view instead of the
    main one's, which still decides the switch and the seek. A detector trained for precision on scenes like
    the user's can veto the places the main one switches to there. It runs only during looks (its goal image
    is encoded at the first). None (the default): the main encoder judges its own places."""
    verify_rule: str = "replace"
    """How the look reads the two encoders with ``verify_checkpoint``: replace (the verifier's prediction alone, a
    veto on the detector's places) or either (of the two, the prediction with the higher v, view by view: a
    place either encoder sees the goal at confirms)."""
    verify_checkpoint_sha256: str | None = None
    """Recorded by the runner: the content hash of ``verify_checkpoint``."""
    range_calibration_sha256: str | None = None
    """Recorded by the runner: the content hash of the range calibration."""


@dataclass(frozen=True)
class LearnedMapperSettings:
    """The depth-free mapper (``--mapper learned``, ``mapping.learned``)."""

    checkpoint: str | None = None
    """Its checkpoint (a .safetensors with its .json, or a ``train mapper`` run directory). None: the mapper
    shipped with ans-debit (``mapping/weights/MODEL_CARD.md``)."""
    threads: int = 1
    """torch threads (0: torch's default; one keeps episodes bit-identical whatever ``--workers`` is)."""
    obstacle_threshold: float | None = None
    """A patch cell is an obstacle where the predicted probability exceeds this (explored: 0.5). None: the
    checkpoint's own level (``mapping.checkpoints.obstacle_level``): a mapper trained with
    ``--obstacle-weight`` w over-calls obstacles at 0.5, and w / (1 + w) undoes the weight (0.75 for w = 3)."""
    checkpoint_sha256: str | None = None
    """Recorded by the runner: the content hash of the checkpoint (and of its JSON)."""


@dataclass(frozen=True)
class AgentConfig:
    """The agent (``agent.*`` in a run config). Component settings are nested; each component receives only
    its own section."""

    kind: str = "ans"
    """ans (the navigator) or shortest-path (the privileged oracle agent)."""
    mapper: str = "learned"
    """Mapper component (``REGISTRY['mapper']``): the depth-free learned mapper by default."""
    pose: str = "corrected"
    """Pose source (``REGISTRY['pose']``): odometry corrected by matching by default."""
    perception: str = "debit"
    """Goal detector (``REGISTRY['perception']``): the shipped DEBiT encoder by default."""
    policy: str = "frontier"
    """Global policy (``REGISTRY['policy']``)."""
    global_every_steps: int = 25
    """Long-term goal period (steps)."""
    initial_spin: bool = True
    """Turn a full circle at the start (turns cost no path length) to map the surroundings and look for the
    goal before choosing where to go."""
    look_every_m: float | None = None
    """While exploring, turn a full circle after each this many metres walked since the last circle (turns
    cost no path length; a view that shows the goal needs the goal camera's direction). None: only the
    initial circle."""
    look_min_new_m2: float = 0.0
    """...but only where the circle would see at least this much ground the map has not seen (m^2, rays
    cast on the agent's own map to the projection's range, stopped by its obstacles): no circle is spent
    where everything around is already mapped."""
    look_within_m: float | None = None
    """...and only within this straight-line distance of where the episode began (metres): an ImageNav goal
    lies a few metres from the start, and far from it the search goes on at full speed. None: anywhere."""
    look_until_step: int | None = None
    """...and only before this step: a long search goes on at full speed (a circle is 360 / turn_angle_deg
    steps of the episode's budget). None: at any step."""
    revisit_again: bool = True
    """Once no frontier is left and every explored place lies within 1.5 m of the trajectory (the revisit
    points of ``ANSAgent._revisit_goal`` used up), go on revisiting: the explored place farthest from the
    earlier revisit points alone, each with a full circle, starting the round again when those run out too.
    On by default since 2026-12-24 (two of 16 traced failures on v1 70,000- had turned in place for 515 and 562
    of their 1,000 steps; docs/generalization.md). False: the agent turns in place for the rest of the episode
    (a map it has fully explored without seeing the goal)."""
    parallel_perception: bool = True
    """Run the goal detector in a second thread while the mapper and the pose work on the same observation
    (both read only the observation; the step's result is the same, bit for bit). Only for detectors that
    declare it safe (``parallel_safe``: DEBiT) beside a mapper that runs a network (``overlaps_perception``:
    the learned one; beside the cheap depth projection the thread costs more than it hides). On one free
    core it gains nothing; on two it hides the shorter of the encoder and the learned mapper."""
    turn_angle_deg: float = 10.0
    """The agent's own belief of its turn step (degrees): full circles take 360 / this turns, and the planner
    turns while its heading error exceeds about half of it. The environment's real turn is
    ``env.motion.turn_angle_deg``."""
    switch: SwitchConfig = field(default_factory=SwitchConfig)
    instance: InstanceConfig = field(default_factory=InstanceConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    frontier: FrontierConfig = field(default_factory=FrontierConfig)
    policy_net: LearnedPolicyConfig = field(default_factory=LearnedPolicyConfig)
    """The learned global policy's settings (``--policy learned``, ``planning.learned``)."""
    projection: MapperConfig = field(default_factory=MapperConfig)
    learned: LearnedMapperSettings = field(default_factory=LearnedMapperSettings)
    correction: CorrectionConfig = field(default_factory=CorrectionConfig)
    map: MapConfig = field(default_factory=MapConfig)
    oracle: OraclePerceptionConfig = field(default_factory=OraclePerceptionConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    debit: DebitPerceptionConfig = field(default_factory=DebitPerceptionConfig)
    shortest_path: ShortestPathConfig = field(default_factory=ShortestPathConfig)


CONFIRM_RATIOS = {"oracle": 0.6}
"""``agent.switch.confirm_ratio`` when it is None, by perception (any other: 1, a view with v > T only)."""


def with_confirm_ratio(cfg: AgentConfig) -> AgentConfig:
    """``cfg`` with ``switch.confirm_ratio`` filled in from its perception where it is None."""
    if cfg.switch.confirm_ratio is not None:
        return cfg
    ratio = CONFIRM_RATIOS.get(cfg.perception, 1.0)
    return replace(cfg, switch=replace(cfg.switch, confirm_ratio=ratio))
