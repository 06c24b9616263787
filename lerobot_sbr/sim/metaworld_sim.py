"""MetaWorld tasks for lerobot-sbr: seeded resets, scripted experts, a fast off-screen renderer.

What the dataset generator (:mod:`lerobot_sbr.sim.metaworld_data`) and the ``sbr_metaworld`` eval env
(:mod:`lerobot_sbr.sim.metaworld_env`) share, so both produce the same observations:

- ``observation.state`` = the first 4 entries of MetaWorld's 39-d observation (hand xyz, gripper opening),
  ``observation.environment_state`` = the other 35 (object poses, the previous frame's 18, goal xyz).
- Resets: ``env.seed(s)`` then ``env.reset(seed=s)`` (MetaWorld ignores the ``reset`` seed; without the
  ``seed`` call resets are not reproducible). Object and goal positions are drawn from the task's random
  reset space by the env's seeded generator, the goal is observable (MetaWorld's ``goal_observable``
  variants, as in MT1).
- Cameras are rendered with :class:`FastRenderer` (no shadows, reflections or MSAA: ~9x faster on a CPU
  than MetaWorld's defaults). Headless rendering uses ``MUJOCO_GL`` (default ``egl`` here; ``osmesa``
  works too), which must be set before MuJoCo is imported.

Fidelity notes: metaworld 3.0.0-3.1.x with mujoco 3.3.0 (mujoco 4.x crashes every MetaWorld env).
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import warnings
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from lerobot_sbr.errors import SBRError
from lerobot_sbr.versions import package_versions

logger = logging.getLogger(__name__)

OBS_DIM = 39
STATE_DIM = 4
ENV_STATE_DIM = OBS_DIM - STATE_DIM
ACTION_DIM = 4
FPS = 80  # MetaWorld's control rate: 5 MuJoCo steps of 2.5 ms per env step
MAX_PATH_LENGTH = 500  # MetaWorld's own episode limit
DEFAULT_MUJOCO_GL = "egl"
# Cameras whose MuJoCo image is upside down (LeRobot's metaworld env flips corner2 the same way).
FLIPPED_CAMERAS = frozenset({"corner", "corner2"})
CAMERAS = ("topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV")
DEFAULT_CAMERAS = ("corner2", "gripperPOV")

STATE_NAMES = ["hand_x", "hand_y", "hand_z", "gripper_opening"]
_OBJ_NAMES = [f"obj{i}_{c}" for i in range(2) for c in ("x", "y", "z", "q0", "q1", "q2", "q3")]
ENV_STATE_NAMES = (
    _OBJ_NAMES
    + [f"prev_{n}" for n in STATE_NAMES]
    + [f"prev_{n}" for n in _OBJ_NAMES]
    + ["goal_x", "goal_y", "goal_z"]
)
ACTION_NAMES = ["dx", "dy", "dz", "grip"]
assert len(ENV_STATE_NAMES) == ENV_STATE_DIM

# MuJoCo picks its GL backend when it is first imported: set the headless default as early as possible.
os.environ.setdefault("MUJOCO_GL", DEFAULT_MUJOCO_GL)

SIM_PACKAGES = ("metaworld", "mujoco")
INSTALL_HINT = "install the simulation extra: pip install -e '.[sim]' (metaworld 3.0.0-3.1.x, mujoco==3.3.0)"


def import_metaworld() -> Any:
    """Imports MetaWorld (and MuJoCo) with headless rendering set up; returns the ``metaworld`` module.

    Sets ``MUJOCO_GL`` to ``egl`` unless it is set already; it must be set before MuJoCo is first imported.

    Raises:
        SBRError: MetaWorld or MuJoCo is missing, or MuJoCo is a 4.x release.
    """
    os.environ.setdefault("MUJOCO_GL", DEFAULT_MUJOCO_GL)
    logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)  # "No OpenGL_accelerate" banner
    try:
        mujoco = importlib.import_module("mujoco")
    except ImportError as e:
        raise SBRError(f"MuJoCo is not installed ({e}); {INSTALL_HINT}.") from e
    if int(mujoco.__version__.split(".")[0]) >= 4:
        raise SBRError(f"mujoco {mujoco.__version__} crashes MetaWorld; {INSTALL_HINT}.")
    try:
        return importlib.import_module("metaworld")
    except ImportError as e:
        raise SBRError(f"MetaWorld is not installed ({e}); {INSTALL_HINT}.") from e


def render_backend() -> str:
    """The MuJoCo GL backend in use (``MUJOCO_GL``), for the dataset labels."""
    return os.environ.get("MUJOCO_GL", DEFAULT_MUJOCO_GL)


def versions() -> dict[str, str]:
    """Versions of the simulator packages and the render backend (the dataset labels' ``versions``)."""
    found = package_versions(SIM_PACKAGES)
    return {"metaworld": found["metaworld"], "mujoco": found["mujoco"], "mujoco_gl": render_backend()}


@cache
def task_descriptions() -> dict[str, str]:
    """Natural-language task descriptions of LeRobot's metaworld env (its ``metaworld_config.json``)."""
    import lerobot.envs

    path = Path(lerobot.envs.__file__).parent / "metaworld_config.json"
    try:
        return dict(json.loads(path.read_text())["TASK_DESCRIPTIONS"])
    except (OSError, KeyError, json.JSONDecodeError):
        logger.warning("No task descriptions in %s; using task names.", path)
        return {}


def task_description(task: str) -> str:
    """LeRobot's description of ``task`` (e.g. "Pick and place a puck to a goal"), else the task name."""
    return task_descriptions().get(task, task)


def known_tasks() -> list[str]:
    """Names of all MetaWorld v3 tasks (e.g. ``pick-place-v3``)."""
    import_metaworld()
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return sorted(ALL_V3_ENVIRONMENTS)


def check_task(task: str) -> None:
    """Raises SBRError naming the known tasks when ``task`` is not a MetaWorld v3 task."""
    tasks = known_tasks()
    if task not in tasks:
        raise SBRError(f"Unknown MetaWorld task {task!r}; choose one of: {', '.join(tasks)}.")


def check_cameras(cameras: tuple[str, ...] | list[str]) -> None:
    """Raises SBRError for unknown or repeated camera names."""
    unknown = [c for c in cameras if c not in CAMERAS]
    if unknown:
        raise SBRError(f"Unknown MetaWorld camera(s) {unknown}; choose from {list(CAMERAS)}.")
    if len(set(cameras)) != len(cameras):
        raise SBRError(f"Camera names repeat in {list(cameras)}.")


def expert_policy(task: str) -> Any:
    """A new instance of MetaWorld's scripted policy for ``task``, from its ``ENV_POLICY_MAP`` (which knows
    the names that do not follow the task's: ``peg-insert-side-v3`` -> ``SawyerPegInsertionSideV3Policy``)."""
    import_metaworld()
    from metaworld.policies import ENV_POLICY_MAP

    if task not in ENV_POLICY_MAP:
        raise SBRError(
            f"MetaWorld has no scripted policy for {task!r}; choose one of: {', '.join(ENV_POLICY_MAP)}."
        )
    return ENV_POLICY_MAP[task]()


def split_obs(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(``observation.state``, ``observation.environment_state``) of a 39-d MetaWorld observation."""
    obs = np.asarray(obs, dtype=np.float32)
    return obs[:STATE_DIM].copy(), obs[STATE_DIM:].copy()


class FastRenderer:
    """Off-screen RGB renderer of a few cameras at one small size, with the CPU-expensive effects off.

    Shadows, reflections, the skybox and multisampling are off (MSAA is fixed when the GL context is made,
    so it is turned off first). On a 2-core CPU (Mesa llvmpipe through EGL) that takes a 64x64 frame from
    ~160-190 ms (MetaWorld's settings) to ~10-15 ms; the background is black instead of the sky.

    Args:
        model: The ``mujoco.MjModel`` (its ``vis.quality.offsamples`` is set to 0).
        size: Side of the square frames.
        cameras: Camera names of the model.
    """

    def __init__(self, model: Any, size: int, cameras: tuple[str, ...]) -> None:
        import mujoco

        if size < 8:
            raise SBRError(f"Image size {size} is too small; use at least 8 (or 0 for no cameras).")
        model.vis.quality.offsamples = 0
        model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), size)
        model.vis.global_.offheight = max(int(model.vis.global_.offheight), size)
        self.size = size
        self.cameras = tuple(cameras)
        try:
            self._renderer = mujoco.Renderer(model, height=size, width=size)
        except Exception as e:  # mujoco.FatalError, EGL/OSMesa errors
            raise SBRError(
                f"MuJoCo cannot render off-screen with MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} ({e}). "
                "Set MUJOCO_GL=egl (Debian: libegl1 libegl-mesa0 libgl1-mesa-dri) or MUJOCO_GL=osmesa "
                "(libosmesa6) before MuJoCo is first imported, or record no cameras (--image-size 0)."
            ) from e
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = False

    def render(self, data: Any, camera: str) -> np.ndarray:
        """One (size, size, 3) uint8 frame of ``camera``, upright."""
        self._renderer.update_scene(data, camera=camera)
        image = self._renderer.render()
        if camera in FLIPPED_CAMERAS:
            image = image[::-1, ::-1]
        return np.ascontiguousarray(image)

    def render_all(self, data: Any) -> dict[str, np.ndarray]:
        """A frame of every camera, by name."""
        return {camera: self.render(data, camera) for camera in self.cameras}

    def close(self) -> None:
        """Frees the GL context."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class MetaWorldTask:
    """One MetaWorld task with a goal-observable, seeded environment and its scripted expert.

    Args:
        task: MetaWorld v3 task name, e.g. ``pick-place-v3``.
        max_steps: Episode limit (MetaWorld's own is 500 steps).
        image_size: Side of the rendered camera frames; 0 for none.
        cameras: Cameras to render (see :data:`CAMERAS`).
    """

    def __init__(
        self, task: str, max_steps: int = MAX_PATH_LENGTH, image_size: int = 0, cameras: tuple[str, ...] = ()
    ) -> None:
        import_metaworld()
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

        check_task(task)
        if max_steps < 1:
            raise SBRError(f"Episode length must be >= 1, got {max_steps}.")
        if image_size and cameras:
            check_cameras(cameras)
        self.task = task
        # seed=0: MetaWorld's constructor resets once with numpy's global generator unless it is seeded
        # (and then restores the global state).
        self.env = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task}-goal-observable"](seed=0)
        self.env._freeze_rand_vec = False  # a new object/goal position at every reset
        self.env.seeded_rand_vec = True  # drawn by env.np_random, which env.seed() seeds
        self.env.max_path_length = max(int(max_steps), 1)
        self.expert = expert_policy(task)
        self.renderer = (
            FastRenderer(self.env.model, image_size, tuple(cameras)) if image_size and cameras else None
        )
        self.obs: np.ndarray | None = None

    def reset(self, seed: int) -> np.ndarray:
        """Resets to the initial state of ``seed`` (``env.seed`` first: reproducible); returns the obs."""
        self.env.seed(int(seed))
        obs, _ = self.env.reset(seed=int(seed))
        self.obs = np.asarray(obs, dtype=np.float64)
        return self.obs

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool]:
        """Applies ``action`` (clipped to [-1, 1]); returns (obs, reward, success, truncated)."""
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        obs, reward, _, truncated, info = self.env.step(action)
        self.obs = np.asarray(obs, dtype=np.float64)
        return self.obs, float(reward), bool(info.get("success", 0.0)), bool(truncated)

    def expert_action(self, obs: np.ndarray | None = None) -> np.ndarray:
        """The scripted expert's action for ``obs`` (default: the current observation), clipped."""
        obs = self.obs if obs is None else obs
        with warnings.catch_warnings():  # the gains saturate on purpose; MetaWorld warns at every step
            warnings.simplefilter("ignore", UserWarning)
            action = self.expert.get_action(obs)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def goal(self) -> np.ndarray:
        """The goal position the observation shows (its last 3 entries)."""
        assert self.obs is not None, "reset() first"
        return self.obs[-3:].copy()

    def images(self) -> dict[str, np.ndarray]:
        """Frames of the configured cameras in the current state (empty without cameras)."""
        return self.renderer.render_all(self.env.data) if self.renderer is not None else {}

    def close(self) -> None:
        """Frees the renderer and the MuJoCo env."""
        if self.renderer is not None:
            self.renderer.close()
            self.renderer = None
        self.env.close()
