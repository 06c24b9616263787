"""The embedded default dataset: a 2-D point arm that picks a block and places it on a goal.

No simulator is needed. Expert episodes run a scripted controller; imperfect episodes are what teleoperation
produces besides: noisy attempts, random motion, recoveries (random motion, then the expert takes over),
wrong goals and failed grasps. Every episode starts from the same distribution of initial states.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from lerobot_sbr.datasets.episode_writer import EpisodeArrays, write_episodes
from lerobot_sbr.errors import SBRError

TASK = "pick the block and place it on the goal"
KINDS = ("expert", "noisy", "random", "recovery", "wrong_goal", "failed_grasp")
LABELS_FILE = "meta/toy_reach_labels.json"
DEFAULT_REPO_ID = "lerobot_sbr/toy_reach"


@dataclass
class ToyReachConfig:
    """Generator settings.

    Attributes:
        n_expert: Expert episodes (written first, episodes 0..n_expert-1).
        n_imperfect: Imperfect episodes, cycling through ``mix``.
        episode_length: Frames per episode.
        image_size: Side of a rendered top-down camera ``observation.images.top``; 0 for none.
        fps: Frames per second.
        seed: Seed of everything.
        mix: Imperfect kinds to cycle through.
        noise: Action noise σ of the ``noisy`` kind.
    """

    n_expert: int = 10
    n_imperfect: int = 40
    episode_length: int = 60
    image_size: int = 0
    fps: int = 10
    seed: int = 0
    mix: tuple[str, ...] = field(default=("noisy", "random", "recovery", "wrong_goal", "failed_grasp"))
    noise: float = 0.5


MAX_STEP = 0.08
GOAL = np.array([0.75, 0.75])


def _expert_action(
    hand: np.ndarray, block: np.ndarray, holding: bool, goal: np.ndarray, release_early: bool = False
) -> np.ndarray:
    if not holding and np.linalg.norm(block - goal) < 0.05:
        away = np.clip((hand - block) / MAX_STEP + 0.5, -1, 1)
        return np.array([away[0], away[1], -1.0], dtype=np.float32)
    target = goal if holding else block
    delta = np.clip((target - hand) / MAX_STEP, -1, 1)
    dist = np.linalg.norm(target - hand)
    if holding:
        grip = -1.0 if dist < 0.03 or (release_early and dist < 0.35) else 1.0
    else:
        grip = 1.0 if dist < 0.03 else -1.0
    return np.array([delta[0], delta[1], grip], dtype=np.float32)


def _step(hand, block, holding, action):
    hand = np.clip(hand + MAX_STEP * np.clip(action[:2], -1, 1), 0.0, 1.0)
    if action[2] > 0 and (holding or np.linalg.norm(block - hand) < 0.04):
        holding = True
    elif action[2] <= 0:
        holding = False
    if holding:
        block = hand.copy()
    return hand, block, holding


def _render(hand, block, goal, holding, size) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size] / (size - 1)
    img = np.full((size, size, 3), 235, dtype=np.uint8)
    ring = np.abs(np.hypot(xx - goal[0], yy - goal[1]) - 0.06) < 0.02
    img[ring] = (40, 170, 60)
    sq = (np.abs(xx - block[0]) < 0.05) & (np.abs(yy - block[1]) < 0.05)
    img[sq] = (40, 80, 200)
    hand_disk = np.hypot(xx - hand[0], yy - hand[1]) < (0.035 if holding else 0.05)
    img[hand_disk] = (210, 40, 40)
    return img


def generate_episode(kind: str, rng: np.random.Generator, config: ToyReachConfig) -> dict[str, np.ndarray]:
    """Runs one episode of ``kind``; returns per-frame arrays (state, env state, action, success, images)."""
    if kind not in KINDS:
        raise SBRError(f"Unknown toy episode kind {kind!r}; choose from {KINDS}.")
    hand = rng.uniform(0.05, 0.45, size=2)
    block = rng.uniform(0.2, 0.6, size=2)
    goal = GOAL + rng.uniform(-0.1, 0.1, size=2)
    wrong_goal = np.array([0.15, 0.85]) + rng.uniform(-0.05, 0.05, size=2)
    holding = False
    handover = int(rng.integers(config.episode_length // 4, config.episode_length // 2))
    random_dir = rng.uniform(-1, 1, size=2)
    out: dict[str, list] = {"state": [], "env": [], "action": [], "success": [], "image": []}
    for t in range(config.episode_length):
        state = np.array([hand[0], hand[1], float(holding)], dtype=np.float32)
        env = np.array([block[0], block[1], goal[0], goal[1]], dtype=np.float32)
        success = (not holding) and np.linalg.norm(block - goal) < 0.05
        if kind == "expert":
            action = _expert_action(hand, block, holding, goal)
        elif kind == "noisy":
            action = _expert_action(hand, block, holding, goal)
            action[:2] += rng.normal(0, config.noise, size=2)
        elif kind == "wrong_goal":
            action = _expert_action(hand, block, holding, wrong_goal)
        elif kind == "failed_grasp":
            action = _expert_action(hand, block, holding, goal, release_early=True)
        elif kind == "random" or (kind == "recovery" and t < handover):
            if rng.random() < 0.1:
                random_dir = rng.uniform(-1, 1, size=2)
            action = np.array([*random_dir, rng.choice([-1.0, 1.0], p=[0.8, 0.2])], dtype=np.float32)
        else:
            action = _expert_action(hand, block, holding, goal)
        action = np.clip(action, -1, 1).astype(np.float32)
        out["state"].append(state)
        out["env"].append(env)
        out["action"].append(action)
        out["success"].append(bool(success))
        if config.image_size:
            out["image"].append(_render(hand, block, goal, holding, config.image_size))
        hand, block, holding = _step(hand, block, holding, action)
    return {k: np.asarray(v) for k, v in out.items() if v}


def episode_kinds(config: ToyReachConfig) -> list[str]:
    """Kind of each episode: experts first, then the imperfect mix in turn."""
    return ["expert"] * config.n_expert + [config.mix[i % len(config.mix)] for i in range(config.n_imperfect)]


def toy_features(image_size: int) -> dict:
    """LeRobot feature spec of the toy dataset."""
    features = {
        "observation.state": {"dtype": "float32", "shape": (3,), "names": ["hand_x", "hand_y", "gripper"]},
        "observation.environment_state": {
            "dtype": "float32",
            "shape": (4,),
            "names": ["block_x", "block_y", "goal_x", "goal_y"],
        },
        "action": {"dtype": "float32", "shape": (3,), "names": ["dx", "dy", "grip"]},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }
    if image_size:
        features["observation.images.top"] = {
            "dtype": "video",
            "shape": (image_size, image_size, 3),
            "names": ["height", "width", "channels"],
        }
    return features


def episode_arrays(episode: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """An episode of :func:`generate_episode` by feature name (:func:`toy_features`, camera if rendered)."""
    arrays = {
        "observation.state": episode["state"],
        "observation.environment_state": episode["env"],
        "action": episode["action"],
        "next.success": episode["success"],
    }
    if "image" in episode:
        arrays["observation.images.top"] = episode["image"]
    return arrays


def _generated_episodes(
    config: ToyReachConfig, kinds: list[str], successes: list[bool]
) -> Iterator[EpisodeArrays]:
    """Generates the episodes of ``kinds`` one at a time; appends whether each succeeded to ``successes``."""
    rng = np.random.default_rng(config.seed)
    for kind in kinds:
        episode = generate_episode(kind, rng, config)
        successes.append(bool(episode["success"][-1]))
        yield EpisodeArrays(TASK, episode_arrays(episode))


def write_toy_reach_dataset(
    out: str | Path,
    config: ToyReachConfig | None = None,
    repo_id: str = DEFAULT_REPO_ID,
    force: bool = False,
) -> Path:
    """Generates the dataset into ``out`` (atomically) and returns its path.

    A ``meta/toy_reach_labels.json`` file records each episode's kind and whether it succeeded.
    """
    from lerobot_sbr.datasets.staging import staged_output

    config = config or ToyReachConfig()
    if config.n_expert < 1 or config.n_imperfect < 0:
        raise SBRError("--n-expert must be >= 1 and --n-imperfect >= 0.")
    out = Path(out).resolve()
    kinds = episode_kinds(config)
    successes: list[bool] = []
    with staged_output(out, force) as stage:
        episodes = _generated_episodes(config, kinds, successes)
        write_episodes(stage, repo_id, config.fps, toy_features(config.image_size), episodes)
        labels = {
            "config": asdict(config),
            "episodes": [
                {"episode_index": i, "kind": k, "success": s}
                for i, (k, s) in enumerate(zip(kinds, successes, strict=True))
            ],
        }
        (stage / LABELS_FILE).write_text(json.dumps(labels, indent=2))
    return out
