"""The ``sbr_metaworld`` env type of ``lerobot-eval``: MetaWorld tasks with the datasets' observation layout.

``lerobot-eval --policy.path=... --env.type=sbr_metaworld --env.task=pick-place-v3 --eval.n_episodes=50``
rolls a policy out and reports the success rate. The observations are those of
``lerobot-sbr make-dataset metaworld``: ``observation.state`` (hand xyz, gripper opening),
``observation.environment_state`` (the other 35 entries of MetaWorld's observation) and, unless
``--env.cameras=none``, one small frame per camera (``observation.images.<camera>``) from the fast renderer
(``--env.image_size``, default 64). An episode ends when the task succeeds or after ``--env.episode_length``
steps. ``--env.task`` may list several tasks (``pick-place-v3,push-v3``); each is reported on its own.

Importing this module registers the env type (``EnvConfig.register_subclass``) and the gym id
``lerobot_sbr/MetaWorld-v0`` (``gym.make("lerobot_sbr/MetaWorld-v0", task="push-v3")``); MetaWorld itself is
imported when the first env is reset, inside the vector-env worker.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from lerobot_sbr.errors import SBRError
from lerobot_sbr.sim.metaworld_sim import (
    ACTION_DIM,
    CAMERAS,
    DEFAULT_CAMERAS,
    ENV_STATE_DIM,
    FPS,
    STATE_DIM,
    FastRenderer,
    MetaWorldTask,
    check_cameras,
    check_task,
    split_obs,
    task_description,
)

logger = logging.getLogger(__name__)

ENV_TYPE = "sbr_metaworld"
GYM_ID = "lerobot_sbr/MetaWorld-v0"
DEFAULT_EPISODE_LENGTH = 200  # as the generator's MetaWorldDataConfig.episode_length


def parse_cameras(cameras: str | list[str] | tuple[str, ...] | None) -> tuple[str, ...]:
    """Camera names from ``"corner2,gripperPOV"`` (or a sequence); ``""``, ``"none"`` or None for none."""
    if cameras is None:
        return ()
    if isinstance(cameras, str):
        cameras = [cameras]
    names = tuple(c.strip() for v in cameras for c in str(v).split(",") if c.strip())
    if names in ((), ("none",)):
        return ()
    check_cameras(names)
    return names


class SbrMetaWorldGymEnv(gym.Env):
    """A MetaWorld task as a gym env with lerobot-sbr's observation layout.

    Observations: ``{"agent_pos": (4,) float32, "environment_state": (35,) float32,
    "pixels": {camera: (H, W, 3) uint8}}`` (``pixels`` only with cameras), which LeRobot's
    ``preprocess_observation`` maps to ``observation.state``, ``observation.environment_state`` and
    ``observation.images.<camera>``. Actions: 4-d in [-1, 1] (clipped). ``terminated`` when the task
    succeeds, ``truncated`` after ``episode_length`` steps; ``info["is_success"]`` as lerobot-eval reads it.

    ``reset(seed=s)`` gives the initial state of seed ``s`` exactly as the dataset generator does
    (``env.seed(s)`` then ``env.reset``); ``reset()`` without a seed draws the next initial-state seed from
    the env's generator.

    Args:
        task: MetaWorld v3 task.
        episode_length: Most steps per episode.
        cameras: Cameras to observe (comma-separated string or sequence; empty for state only).
        image_size: Side of the camera frames.
        render_size: Side of ``render()`` frames (lerobot-eval's videos); 0 = ``image_size``.
        render_camera: Camera of ``render()``; "" = the first observed camera, else ``corner2``.
        render_mode: Only ``rgb_array``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": FPS}

    def __init__(
        self,
        task: str = "pick-place-v3",
        episode_length: int = DEFAULT_EPISODE_LENGTH,
        cameras: str | tuple[str, ...] = DEFAULT_CAMERAS,
        image_size: int = 64,
        render_size: int = 0,
        render_camera: str = "",
        render_mode: str = "rgb_array",
    ) -> None:
        super().__init__()
        self.cameras = parse_cameras(cameras)
        if episode_length < 1:
            raise SBRError(f"episode_length must be >= 1, got {episode_length}.")
        if self.cameras and image_size < 8:
            raise SBRError(f"image_size must be >= 8 with cameras, got {image_size}.")
        if render_camera and render_camera not in CAMERAS:
            raise SBRError(f"Unknown render camera {render_camera!r}; choose from {list(CAMERAS)}.")
        self.task = task
        self.task_description = task_description(task)
        self.episode_length = int(episode_length)
        self._max_episode_steps = self.episode_length  # read by lerobot-eval's rollout
        self.image_size = int(image_size)
        self.render_size = int(render_size) or self.image_size or 64
        self.render_camera = render_camera or (self.cameras[0] if self.cameras else "corner2")
        self.render_mode = render_mode
        obs_spaces: dict[str, spaces.Space] = {
            "agent_pos": spaces.Box(-np.inf, np.inf, shape=(STATE_DIM,), dtype=np.float32),
            "environment_state": spaces.Box(-np.inf, np.inf, shape=(ENV_STATE_DIM,), dtype=np.float32),
        }
        if self.cameras:
            obs_spaces["pixels"] = spaces.Dict(
                {
                    camera: spaces.Box(0, 255, shape=(self.image_size, self.image_size, 3), dtype=np.uint8)
                    for camera in self.cameras
                }
            )
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
        self._sim: MetaWorldTask | None = None  # built on first reset (inside the vector-env worker)
        self._render_renderer: FastRenderer | None = None
        self._pixels: dict[str, np.ndarray] = {}
        self._steps = 0

    def _ensure_sim(self) -> MetaWorldTask:
        if self._sim is None:
            self._sim = MetaWorldTask(self.task, self.episode_length, self.image_size, self.cameras)
        return self._sim

    def _observation(self, obs: np.ndarray) -> dict[str, Any]:
        state, env_state = split_obs(obs)
        out: dict[str, Any] = {"agent_pos": state, "environment_state": env_state}
        if self.cameras:
            self._pixels = self._ensure_sim().images()
            out["pixels"] = dict(self._pixels)
        return out

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """Starts an episode from the initial state of ``seed`` (or of the next seed of the env's stream)."""
        super().reset(seed=seed)
        sim = self._ensure_sim()
        init_seed = int(seed) if seed is not None else int(self.np_random.integers(0, 2**31))
        obs = sim.reset(init_seed)
        self._steps = 0
        return self._observation(obs), {"is_success": False, "init_seed": init_seed}

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Applies a 4-d action; returns (observation, reward, terminated, truncated, info)."""
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"Expected a {ACTION_DIM}-d action, got shape {np.shape(action)}.")
        obs, reward, success, sim_truncated = self._ensure_sim().step(action)
        self._steps += 1
        truncated = (self._steps >= self.episode_length or sim_truncated) and not success
        info = {"is_success": success, "task": self.task}
        return self._observation(obs), reward, success, truncated, info

    def render(self) -> np.ndarray:
        """An RGB frame of ``render_camera`` (reuses the observation's frame when it is the same view)."""
        sim = self._ensure_sim()
        if self.render_camera in self._pixels and self.render_size == self.image_size:
            return self._pixels[self.render_camera]
        if self._render_renderer is None:
            self._render_renderer = FastRenderer(sim.env.model, self.render_size, (self.render_camera,))
        return self._render_renderer.render(sim.env.data, self.render_camera)

    def close(self) -> None:
        """Frees the renderers and the MuJoCo env."""
        if self._render_renderer is not None:
            self._render_renderer.close()
            self._render_renderer = None
        if self._sim is not None:
            self._sim.close()
            self._sim = None


@EnvConfig.register_subclass(ENV_TYPE)
@dataclass
class SbrMetaWorldEnvConfig(EnvConfig):
    """``--env.type=sbr_metaworld``: MetaWorld with lerobot-sbr's observation layout and fast rendering.

    Attributes:
        task: MetaWorld v3 task, or several separated by commas (each evaluated and reported on its own).
        fps: Control rate (MetaWorld's 80 Hz).
        episode_length: Most steps per episode (the generator's default is the same, 200).
        cameras: Comma-separated cameras (``observation.images.<camera>``); ``none`` for state only.
        image_size: Side of the camera frames (must match the training dataset's).
        render_size: Side of the frames of lerobot-eval's videos; 0 = ``image_size``.
    """

    task: str = "pick-place-v3"
    fps: int = FPS
    episode_length: int = DEFAULT_EPISODE_LENGTH
    cameras: str = ",".join(DEFAULT_CAMERAS)
    image_size: int = 64
    render_size: int = 0
    features: dict[str, PolicyFeature] = field(
        default_factory=lambda: {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(ENV_STATE_DIM,)),
        }
    )
    features_map: dict[str, str] = field(
        default_factory=lambda: {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
        }
    )

    def __post_init__(self) -> None:
        if not self.tasks:
            raise ValueError("--env.task is empty; name a MetaWorld v3 task, e.g. pick-place-v3.")
        if self.episode_length < 1:
            raise ValueError(f"--env.episode_length must be >= 1, got {self.episode_length}.")
        for camera in self.camera_names:
            if self.image_size < 8:
                raise ValueError(f"--env.image_size must be >= 8 with cameras, got {self.image_size}.")
            self.features[f"pixels/{camera}"] = PolicyFeature(
                type=FeatureType.VISUAL, shape=(self.image_size, self.image_size, 3)
            )
            self.features_map[f"pixels/{camera}"] = f"{OBS_IMAGES}.{camera}"

    @property
    def tasks(self) -> list[str]:
        """The task names of ``task``."""
        return [t.strip() for t in (self.task or "").split(",") if t.strip()]

    @property
    def camera_names(self) -> tuple[str, ...]:
        """The cameras of ``cameras`` (validated)."""
        try:
            return parse_cameras(self.cameras)
        except SBRError as e:
            raise ValueError(str(e)) from e

    @property
    def gym_kwargs(self) -> dict:
        return {
            "episode_length": self.episode_length,
            "cameras": self.camera_names,
            "image_size": self.image_size,
            "render_size": self.render_size,
        }

    def create_envs(
        self, n_envs: int, use_async_envs: bool = False
    ) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """One vector env of ``n_envs`` copies per task: ``{task: {0: vec_env}}``.

        Sub-envs freeze once their episode ends (LeRobot's ``FreezeAfterEpisodeEnd``), so a finished copy
        costs nothing while the others run. Asynchronous envs (``--eval.use_async_envs``, n_envs > 1) start
        their workers lazily, one task at a time (:class:`LazyAsyncVectorEnv`), as LeRobot's metaworld env
        does.
        """
        from lerobot.envs.utils import freeze_after_episode_end

        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}.")
        for task in self.tasks:
            check_task(task)  # a clear error here rather than in a worker
        out: dict[str, dict[int, Any]] = {}
        for task in self.tasks:
            fns = [partial(SbrMetaWorldGymEnv, task=task, **self.gym_kwargs) for _ in range(n_envs)]
            if use_async_envs and n_envs > 1:
                out[task] = {0: LazyAsyncVectorEnv([freeze_after_episode_end(fn) for fn in fns])}
            else:
                out[task] = {
                    0: gym.vector.SyncVectorEnv(
                        [freeze_after_episode_end(fn) for fn in fns],
                        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
                    )
                }
        return out


class LazyAsyncVectorEnv:
    """A ``gym.vector.AsyncVectorEnv`` whose worker processes start on first use.

    ``lerobot-eval`` creates every task's vector env up front and evaluates the tasks one after another;
    starting all workers at once would hold tasks x n_envs processes (and their renderers). Spaces and
    metadata come from one env built here and closed at once. Our own class rather than LeRobot's private
    ``lerobot.envs.utils._LazyAsyncVectorEnv``, which may change without notice.
    """

    def __init__(self, env_fns: list):
        """Args: ``env_fns``: zero-argument env factories (already wrapped to freeze at episode end)."""
        self._env_fns = list(env_fns)
        self._env: gym.vector.AsyncVectorEnv | None = None
        self.num_envs = len(self._env_fns)
        probe = self._env_fns[0]()
        try:
            self.single_observation_space = probe.observation_space
            self.single_action_space = probe.action_space
            self.metadata = probe.metadata
        finally:
            probe.close()
        self.observation_space = self.single_observation_space
        self.action_space = self.single_action_space

    def _started(self) -> gym.vector.AsyncVectorEnv:
        if self._env is None:
            self._env = gym.vector.AsyncVectorEnv(
                self._env_fns,
                context="forkserver",
                shared_memory=True,
                autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP,
            )
        return self._env

    @property
    def unwrapped(self) -> LazyAsyncVectorEnv:
        """The env itself (what ``lerobot-eval`` reads attributes from)."""
        return self

    def reset(self, **kwargs):
        """Starts the workers if needed and resets every copy."""
        return self._started().reset(**kwargs)

    def step(self, actions):
        """Steps every copy."""
        return self._started().step(actions)

    def call(self, name: str, *args, **kwargs):
        """Calls a method of every copy."""
        return self._started().call(name, *args, **kwargs)

    def get_attr(self, name: str):
        """An attribute of every copy."""
        return self._started().get_attr(name)

    def close(self) -> None:
        """Stops the workers (nothing to do when they never started)."""
        if self._env is not None:
            self._env.close()
            self._env = None


if GYM_ID not in gym.registry:
    gym.register(GYM_ID, entry_point=f"{__name__}:SbrMetaWorldGymEnv", disable_env_checker=True)
