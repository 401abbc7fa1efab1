"""Gymnasium environments for ImageNav and Instance-ImageNav on the embedded simulator.

Registered as ``ans_debit/ImageNav-v0`` and ``ans_debit/InstanceImageNav-v0`` (importing ``ans_debit``
registers them), with a 1000-step time limit set at registration.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mapping.frames import Pose2D

from . import episodes as ep_mod
from .episodes import Episode, goal_camera_pose, object_footprint, read_episodes
from .labels import relative_pose, visibility
from .motion import Action, Actuation, MotionConfig, Odometry, OdometryConfig, step, to_episode_frame
from .render import CameraConfig, Renderer
from .scenes import TRAIN_SEED_RANGE, load_scene

SHIPPED = {
    ("imagenav", "val"): "imagenav_val.json.gz",
    ("imagenav", "test"): "imagenav_test.json.gz",
    ("instance_imagenav", "val"): "instance_imagenav_val.json.gz",
    ("instance_imagenav", "test"): "instance_imagenav_test.json.gz",
}


def shipped_episodes_path(split: str, task: str = "imagenav") -> Path:
    """Path of an episode set shipped in the package (``ans_debit/data``)."""
    if (task, split) not in SHIPPED:
        choices = sorted({s for t, s in SHIPPED if t == task})
        raise ValueError(
            f"no shipped {task} episodes for split '{split}'; choose one of {', '.join(choices)}, "
            f"or give an episode file"
        )
    return Path(str(resources.files("ans_debit") / "data" / SHIPPED[(task, split)]))


def shipped_episodes(split: str, task: str = "imagenav") -> list[Episode]:
    return read_episodes(shipped_episodes_path(split, task))


class ImageNavEnv(gym.Env):
    """ImageNav: reach the place where the goal image was taken, then call STOP.

    ## Action Space
    ``Discrete(4)``: 0 STOP, 1 MOVE_FORWARD (0.25 m), 2 TURN_LEFT (10 deg), 3 TURN_RIGHT (10 deg).

    ## Observation Space
    ``Dict``: ``rgb`` (112, 112, 3) uint8, the agent camera (HFOV 90, 1.25 m high); ``imagegoal`` (112,
    112, 3) uint8, the goal image (fixed per episode); ``pose`` (3,) float32, the odometry estimate
    (x, z, yaw) in the episode frame: the start pose is (0, 0, 0), axes as ``mapping.frames`` with the
    start heading as yaw 0. It is noisy by default, and so is the motion itself
    (``odometry=OdometryConfig(model='none')`` for neither; ``ans_debit.sim.motion``).
    With ``depth_sensor=True`` also ``depth`` (112, 112) float32, metres along the optical axis (0: no hit).

    ## Rewards
    ``10 * success - (d_t - d_{t-1}) - 0.01`` per step, d = geodesic distance to the goal (metres).

    ## Starting State
    An episode drawn with ``self.np_random`` from the episode set (``options={"episode_index": i}`` or
    ``options={"episode": Episode}`` picks one); the split ``train`` draws a new episode in a random
    training apartment instead.

    ## Episode End
    Terminates on STOP (success if the geodesic distance is below ``success_distance_m``, 1.0 m).
    Truncated by the registration's time limit (1000 steps). ``step`` after termination raises until
    ``reset``. Actions must be integers of the action space (Python or NumPy ints; floats, bools and
    strings are refused rather than truncated).

    ## Arguments
    ``split`` (val | test | train) or ``episodes`` (a list) or ``episodes_file``; ``scenes_dir`` for
    episode files that name mesh files; ``up`` their up axis and ``scale`` their units in metres; ``camera``,
    ``motion``, ``odometry``;
    ``depth_sensor`` adds depth to the observation; ``info_labels`` adds the privileged labels (goal
    relative pose and visibility v*) to ``info``; ``render_mode="rgb_array"``. ``reset(options=...)``
    takes ``episode`` (an ``Episode``) or ``episode_index`` (an int into the episode set).

    ``info`` always carries ground truth for oracle modes: ``agent_pose`` (world x, z, yaw),
    ``geodesic_distance``, ``collided``, ``path_length``, ``episode_id``, ``scene_id``, and after STOP
    ``success``.

    ## Version History
    v0: first version (procedural generator v1).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    task = "imagenav"

    def __init__(
        self,
        split: str | None = "val",
        episodes: list[Episode] | None = None,
        episodes_file: str | None = None,
        scenes_dir: str | None = None,
        up: str = "y",
        scale: float = 1.0,
        camera: CameraConfig = CameraConfig(),
        motion: MotionConfig = MotionConfig(),
        odometry: OdometryConfig = OdometryConfig(),
        success_distance_m: float = 1.0,
        depth_sensor: bool = False,
        info_labels: bool = False,
        render_mode: str | None = None,
        num_train_scenes: int = 1000,
        mipmaps: bool = False,
    ):
        super().__init__()
        if episodes is not None:
            self.episodes = list(episodes)
        elif episodes_file is not None:
            self.episodes = read_episodes(episodes_file)
        elif split == "train":
            self.episodes = []
        else:
            self.episodes = shipped_episodes(split, self.task)
        if episodes is None and split != "train" and not self.episodes:
            raise ValueError("the episode set is empty")
        self.split = split
        self.scenes_dir, self.up, self.scale = scenes_dir, up, float(scale)
        self.camera, self.motion, self.odometry_config = camera, motion, odometry
        self.success_distance_m = success_distance_m
        self.depth_sensor, self.info_labels = depth_sensor, info_labels
        self.render_mode = render_mode
        self.num_train_scenes = num_train_scenes
        self.mipmaps = bool(mipmaps)
        H, W = camera.height_px, camera.width_px
        self.action_space = spaces.Discrete(self._n_actions())
        obs_spaces = {
            "rgb": spaces.Box(0, 255, (H, W, 3), np.uint8),
            "imagegoal": spaces.Box(0, 255, (H, W, 3), np.uint8),
            "pose": spaces.Box(
                np.array([-1e4, -1e4, -np.pi], np.float32),
                np.array([1e4, 1e4, np.pi], np.float32),
                dtype=np.float32,
            ),
        }
        if depth_sensor:
            obs_spaces["depth"] = spaces.Box(0.0, np.inf, (H, W), np.float32)
        self.observation_space = spaces.Dict(obs_spaces)
        self._renderers: dict = {}
        self.episode: Episode | None = None
        self._terminated = False

    def _n_actions(self) -> int:
        return 4

    # --------------------------------------------------------------------------------- helpers
    def _renderer(self, scene) -> Renderer:
        key = id(scene)
        if key not in self._renderers:
            self._renderers.clear()
            self._renderers[key] = Renderer(scene, mipmaps=self.mipmaps)
        return self._renderers[key]

    def _train_episode(self) -> Episode:
        seed = int(self.np_random.integers(TRAIN_SEED_RANGE[0], TRAIN_SEED_RANGE[0] + self.num_train_scenes))
        scene = load_scene(f"procedural:v1/{seed}")
        ep_seed = int(self.np_random.integers(0, 2**31 - 1))
        gen = ep_mod.generate_instance_episodes if self.task == "instance_imagenav" else ep_mod.generate_episodes
        return gen(scene, 1, ep_seed, renderer=self._renderer(scene), id_prefix=f"train-{seed}-{ep_seed}-")[0]

    def _goal_distance(self, x: float, z: float) -> float:
        return self.grid.sample_field(self._goal_field, x, z)

    # privileged accessors (ans_debit.sim.privileged.EnvPrivileged reads these for oracle components)
    def goal_distance(self) -> float:
        """Geodesic distance (metres) from the agent to the goal."""
        return float(self._dist)

    def goal_field(self) -> np.ndarray:
        """The goal's geodesic distance field over the navigable grid (metres)."""
        return self._goal_field

    def goal_labels(self) -> dict:
        """The goal's relative pose (``t``, ``R``: goal camera in the current camera, OpenCV axes) and
        visibility v* at the current step."""
        T_cur = self._cam_T()
        rp = relative_pose(T_cur, self._goal_T)
        vis = visibility(
            self._goal_frame.depth,
            self._goal_cam.hfov_deg,
            self._goal_T,
            self._frame.depth,
            self.camera.hfov_deg,
            T_cur,
        )
        return {"t": rp.t, "R": rp.R, "visibility": vis.v}

    def _setup_goal(self):
        ep = self.episode
        g = ep.goal_pose
        self._goal_field = self.grid.geodesic_field(g.x, g.z)
        T = self.renderer.camera_pose(g, self.camera, pitch_deg=0.0)
        self._goal_cam = self.camera
        return T

    def _obs(self) -> dict:
        # copies: every call returns new arrays (users keep what they are given)
        obs = {
            "rgb": self._frame.rgb.copy(),
            "imagegoal": self._goal_frame.rgb.copy(),
            "pose": np.array(self.odom.pose, np.float32),
        }
        if self.depth_sensor:
            obs["depth"] = self._frame.depth.astype(np.float32, copy=True)
        return obs

    def _cam_T(self):
        return self.renderer.camera_pose(self.pose, self.camera, pitch_deg=self.pitch_deg)

    def camera_to_world(self) -> np.ndarray:
        """Privileged: the current camera-to-world transform (4 x 4, world frame; the evaluator's)."""
        return self._cam_T()

    def _info(self) -> dict:
        info = {
            "agent_pose": np.array(self.pose, np.float64),
            "geodesic_distance": float(self._dist),
            "collided": bool(self._collided),
            "path_length": float(self._path_length),
            "episode_id": self.episode.episode_id,
            "scene_id": self.episode.scene_id,
            "pitch_deg": float(self.pitch_deg),
            "steps": int(self._steps),
        }
        if self.info_labels:
            lab = self.goal_labels()
            info["goal_relative_pose"] = {"t": lab["t"], "R": lab["R"]}
            info["visibility"] = lab["visibility"]
        return info

    # ------------------------------------------------------------------------------------- API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = self._check_options(options)
        if "episode" in options:
            self.episode = options["episode"]
        elif "episode_index" in options:
            self.episode = self.episodes[options["episode_index"]]
        elif self.split == "train" and not self.episodes:
            self.episode = self._train_episode()
        elif not self.episodes:
            raise ValueError("this env has no episode set: pass options={'episode': Episode} to reset()")
        else:
            self.episode = self.episodes[int(self.np_random.integers(len(self.episodes)))]
        self.scene = load_scene(self.episode.scene_id, up=self.up, scenes_dir=self.scenes_dir, scale=self.scale)
        self.grid = self.scene.navgrid
        self.renderer = self._renderer(self.scene)
        start = self.episode.start_pose
        sx, sz = self.grid.snap(start.x, start.z)
        self.pose = Pose2D(sx, sz, start.yaw)
        self.start_pose = self.pose
        self.pitch_deg = 0.0
        self._goal_T = self._setup_goal()
        self._goal_frame = self.renderer.render_T(self._goal_T, self._goal_cam)
        self.odom = Odometry(self.odometry_config, np.random.default_rng(int(self.np_random.integers(2**63 - 1))))
        self.odom.reset()
        self.actuation = Actuation(
            self.odometry_config, self.motion, np.random.default_rng(int(self.np_random.integers(2**63 - 1)))
        )
        self._frame = self.renderer.render_T(self._cam_T(), self.camera)
        self._dist = self._goal_distance(self.pose.x, self.pose.z)
        self._start_dist = self._dist
        self._collided = False
        self._path_length = 0.0
        self._steps = 0
        self._terminated = False
        info = self._info()
        info["goal_pose"] = np.array(self.episode.goal_pose, np.float64)
        info["start_pose"] = np.array(self.pose, np.float64)
        return self._obs(), info

    def _check_options(self, options) -> dict:
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise TypeError(f"reset options must be a dict, not {type(options).__name__}")
        unknown = sorted(set(options) - {"episode", "episode_index"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; this env takes 'episode' or 'episode_index'")
        if "episode" in options and "episode_index" in options:
            raise ValueError("give reset option 'episode' or 'episode_index', not both")
        if "episode" in options and not isinstance(options["episode"], Episode):
            raise TypeError(f"reset option 'episode' must be an Episode, not {type(options['episode']).__name__}")
        if "episode_index" in options:
            i = options["episode_index"]
            if isinstance(i, (bool, np.bool_)) or not isinstance(i, (int, np.integer)):
                raise TypeError(f"reset option 'episode_index' must be an int, not {i!r}")
            if not 0 <= int(i) < len(self.episodes):
                raise ValueError(f"episode_index {int(i)} is outside this env's {len(self.episodes)} episodes")
            options = {**options, "episode_index": int(i)}
        return options

    def _check_action(self, action) -> int:
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
            if isinstance(action, np.ndarray) and action.shape == () and np.issubdtype(action.dtype, np.integer):
                action = int(action)
            else:
                raise TypeError(
                    f"action {action!r} ({type(action).__name__}) is not an integer action of {self.action_space}"
                )
        a = int(action)
        if not self.action_space.contains(a):
            raise ValueError(f"action {a} is not in {self.action_space}")
        return a

    def step(self, action):
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        if self._terminated:
            raise RuntimeError("the episode has terminated (STOP was called); call reset() before step()")
        a = self._check_action(action)
        self._steps += 1
        if a == Action.STOP:
            succ = self._dist < self.success_distance_m
            self._terminated = True
            info = self._info()
            info["success"] = bool(succ)
            return self._obs(), 10.0 * float(succ) - 0.01, True, False, info
        before = self.pose
        if a in (Action.LOOK_UP, Action.LOOK_DOWN):
            sgn = 1.0 if a == Action.LOOK_UP else -1.0
            lim = self.motion.max_tilt_deg
            self.pitch_deg = float(np.clip(self.pitch_deg + sgn * self.motion.tilt_angle_deg, -lim, lim))
            res = step(self.grid, before, Action.STOP, self.motion)
        else:
            res = step(self.grid, before, a, self.motion, self.actuation.sample(a))
        self.pose = res.pose
        self._collided = res.collided
        self._path_length += res.moved_m
        self.odom.update(before, self.pose, a)
        self._frame = self.renderer.render_T(self._cam_T(), self.camera)
        prev = self._dist
        self._dist = self._goal_distance(self.pose.x, self.pose.z)
        reward = -(self._dist - prev) - 0.01
        return self._obs(), float(reward), False, False, self._info()

    def render(self):
        if self.render_mode == "rgb_array":
            return self._frame.rgb
        return None

    def episode_frame_pose(self) -> Pose2D:
        """The true agent pose in the episode frame (the oracle twin of the odometry observation)."""
        return to_episode_frame(self.start_pose, self.pose)


class InstanceImageNavEnv(ImageNavEnv):
    """Instance-ImageNav: find the specific piece of furniture shown in the goal image, then call STOP.

    Differences from ``ImageNavEnv``:

    ## Action Space
    ``Discrete(6)``: ImageNav's four plus 4 LOOK_UP and 5 LOOK_DOWN (30 deg camera tilt, +-60 deg).

    ## Observation Space
    ``imagegoal`` is taken by a camera of another FOV (40-90 deg) and height (0.8-1.6 m), pitched to
    look at the goal object (from the episode's ``goals[0].camera``); it is resized to the agent's image
    size. ``imagegoal_camera`` (float32, 3): that camera's horizontal FOV (deg), height above the floor (m)
    and pitch (deg, > 0 looks up), the goal image's metadata as the episode gives it (habitat's
    Instance-ImageNav episodes carry the goal camera's parameters beside its image).

    ## Episode End
    Success: STOP within ``success_distance_m`` (1.0 m) geodesic distance of the goal object's
    footprint; d in the reward is that distance too.

    ## Version History
    v0: first version. v1: ``imagegoal_camera`` observed.
    """

    task = "instance_imagenav"

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        spaces_ = dict(self.observation_space.spaces)
        spaces_["imagegoal_camera"] = spaces.Box(
            np.array([1.0, 0.0, -90.0], np.float32), np.array([179.0, 10.0, 90.0], np.float32), dtype=np.float32
        )
        self.observation_space = spaces.Dict(spaces_)

    def _n_actions(self) -> int:
        return 6

    def goal_object_footprint(self) -> np.ndarray:
        """Privileged: the goal object's footprint on the navigable grid (bool mask)."""
        return self._goal_footprint

    def _obs(self) -> dict:
        obs = super()._obs()
        c = self.episode.goal_camera or {}
        obs["imagegoal_camera"] = np.array(
            [self._goal_cam.hfov_deg, self._goal_cam.height_m, float(c.get("pitch_deg", 0.0))], np.float32
        )
        return obs

    def _setup_goal(self):
        ep = self.episode
        if not ep.is_instance:
            raise ValueError(f"episode {ep.episode_id} has no goal object; Instance-ImageNav needs goals[0].object_id")
        obj = self.scene.objects[int(ep.goal_object_id)]
        self._goal_footprint = object_footprint(self.grid, obj)
        self._goal_field = self.grid.geodesic_field_to_mask(
            self._goal_footprint, key=("obj", ep.scene_id, int(ep.goal_object_id))
        )
        cam = ep.goal_camera or {}
        self._goal_cam = CameraConfig(
            width_px=self.camera.width_px,
            height_px=self.camera.height_px,
            hfov_deg=float(cam.get("hfov_deg", 90.0)),
            height_m=float(cam.get("height_m", 1.25)),
        )
        return goal_camera_pose(ep, self.grid.floor_y)
