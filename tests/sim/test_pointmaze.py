"""PointMaze (D4RL maze2d style): the planner, `make-dataset pointmaze` and the normalised-score evaluator.

Needs the ``[sim]`` extra (gymnasium-robotics 1.4.2 beside mujoco 3.3.0). Datasets are tiny: the U-maze,
two experts and two short random-goal episodes.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import VENV_BIN, tree_hashes

from lerobot_sbr.sim.pointmaze_data import LABELS_FILE
from lerobot_sbr.sim.pointmaze_eval import evaluate_policy, reference_returns, run_episodes
from lerobot_sbr.sim.pointmaze_sim import MAZES, WaypointPlanner, free_cells, make_env

REPO_ID = "test/pointmaze_umaze"


def _make(cli, out: Path, seed: int = 0, *extra: str):
    args = ["make-dataset", "pointmaze", "--maze", "umaze", "--n-expert", "2", "--n-imperfect", "2"]
    return cli(
        [*args, "--episode-length", "150", "--seed", str(seed), "--out", out, "--repo-id", REPO_ID, *extra]
    )


def _frames(root: Path) -> dict[str, np.ndarray]:
    from lerobot.datasets import LeRobotDataset

    table = LeRobotDataset(REPO_ID, root=root).hf_dataset.with_format("numpy")
    return {k: np.asarray(table[k]) for k in ("observation.state", "action", "episode_index")}


@pytest.mark.parametrize("maze", list(MAZES))
def test_every_maze_goal_is_a_free_cell_and_reachable_from_every_cell(maze):
    env = make_env(maze)
    maze_obj = env.unwrapped.maze
    cells = free_cells(maze_obj.maze_map)
    goal_cell = MAZES[maze].goal_cell
    planner = WaypointPlanner(maze_obj, maze_obj.cell_rowcol_to_xy(np.asarray(goal_cell)))
    env.close()
    assert goal_cell in cells
    assert set(planner.next_cell) == set(cells)  # the shortest-path tree spans the maze


def test_planner_scores_about_100_and_random_about_0():
    r_random, r_expert = reference_returns("umaze", 6, seed=5)
    assert r_expert > 150 > 50 > r_random  # the planner reaches and stays; random actions rarely reach
    env = make_env("umaze")
    planner = WaypointPlanner(env.unwrapped.maze, env.unwrapped.maze.cell_rowcol_to_xy(np.array((1, 1))))
    env.close()
    planned = evaluate_policy("umaze", planner.action, 6, seed=5, references=(r_random, r_expert))
    assert planned.success == pytest.approx(100.0)
    assert 85.0 < planned.score < 115.0  # the same planner aimed at the cell centre, not the noisy goal
    rng = np.random.default_rng(0)
    idle = evaluate_policy(
        "umaze", lambda obs: rng.uniform(-1, 1, 2), 6, seed=5, references=(r_random, r_expert)
    )
    assert abs(idle.score) < 20.0


def test_run_episodes_starts_every_free_cell_but_the_goal():
    starts = []

    def act(env, obs, i):
        if len(starts) == i:
            starts.append(tuple(int(v) for v in env.unwrapped.maze.cell_xy_to_rowcol(obs[:2])))
        return np.zeros(2)

    run_episodes("umaze", act, 6, seed=0)
    env = make_env("umaze")
    expected = {c for c in free_cells(env.unwrapped.maze.maze_map) if c != MAZES["umaze"].goal_cell}
    env.close()
    assert set(starts) == expected


def test_make_dataset_writes_experts_and_random_goal_episodes(cli, tmp_path):
    result = _make(cli, tmp_path / "a")
    assert result.rc == 0, result.err
    info = json.loads((tmp_path / "a" / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == 4
    labels = json.loads((tmp_path / "a" / LABELS_FILE).read_text())
    kinds = [e["kind"] for e in labels["episodes"]]
    assert kinds == ["expert", "expert", "random_goal", "random_goal"]
    experts = labels["episodes"][:2]
    assert all(e["first_reach"] is not None and e["goal_cells"] == [[1, 1]] for e in experts)
    assert all(e["length"] == 150 for e in labels["episodes"][2:])
    frames = _frames(tmp_path / "a")
    assert frames["observation.state"].shape[1] == 4 and frames["action"].shape[1] == 2
    assert np.abs(frames["action"]).max() <= 1.0 + 1e-6


def test_make_dataset_is_a_function_of_its_seed(cli, tmp_path):
    assert _make(cli, tmp_path / "a", seed=1).rc == 0
    assert _make(cli, tmp_path / "b", seed=1).rc == 0
    assert _make(cli, tmp_path / "c", seed=2).rc == 0
    a, b, c = (_frames(tmp_path / n) for n in "abc")
    np.testing.assert_allclose(a["observation.state"], b["observation.state"], rtol=0, atol=1e-6)
    assert a["observation.state"].shape != c["observation.state"].shape or not np.allclose(
        a["observation.state"], c["observation.state"]
    )


def test_make_dataset_writes_the_same_bytes_under_any_hash_seed(tmp_path):
    """Two processes with other ``PYTHONHASHSEED``s (LeRobot's stats key order follows it) write the same
    files: a re-run reproduces a benchmark's data byte for byte."""
    args = ["make-dataset", "pointmaze", "--maze", "umaze", "--n-expert", "1", "--n-imperfect", "1"]
    args += ["--episode-length", "100", "--repo-id", REPO_ID]
    for hash_seed in ("1", "2"):
        env = os.environ | {"PYTHONHASHSEED": hash_seed}
        cmd = [str(VENV_BIN / "lerobot-sbr"), *args, "--out", str(tmp_path / hash_seed)]
        subprocess.run(cmd, env=env, check=True, capture_output=True)
    assert tree_hashes(tmp_path / "1") == tree_hashes(tmp_path / "2")


@pytest.mark.parametrize(
    "args, flag",
    [
        (["pointmaze", "--task", "push-v3"], "--task"),
        (["metaworld", "--maze", "umaze"], "--maze"),
        (["toy-reach", "--maze", "umaze"], "--maze"),
    ],
)
def test_other_kinds_flags_are_refused(cli, tmp_path, args, flag):
    result = cli(["make-dataset", *args, "--out", tmp_path / "x"])
    assert result.rc == 2 and flag in result.err and "Traceback" not in result.err
    assert not (tmp_path / "x").exists()
