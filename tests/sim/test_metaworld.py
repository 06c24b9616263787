"""MetaWorld datasets (`make-dataset metaworld`) and the ``sbr_metaworld`` env type of lerobot-eval.

Needs the ``[sim]`` extra (metaworld 3.1.1, mujoco 3.3.0) and headless rendering (``MUJOCO_GL=egl`` by
default). Datasets are tiny: pick-place-v3, 4 short state-only episodes, and 2 with 32x32 cameras.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported

import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from dataclasses import replace  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from conftest import VENV_BIN, tree_hashes  # noqa: E402

from lerobot_sbr.errors import SBRError  # noqa: E402
from lerobot_sbr.sim.command import make_metaworld  # noqa: E402
from lerobot_sbr.sim.make_dataset_config import (  # noqa: E402
    MakeDatasetConfig,
    MakeDatasetOutput,
    MetaWorldGenerator,
)
from lerobot_sbr.sim.metaworld_data import (  # noqa: E402
    KINDS,
    LABELS_FILE,
    KindController,
    MetaWorldDataConfig,
    ensure_metaworld_dataset,
    generate_episode,
    parse_mix,
    plan_kind,
    read_labels,
    write_metaworld_dataset,
)
from lerobot_sbr.sim.metaworld_env import ENV_TYPE, SbrMetaWorldEnvConfig  # noqa: E402
from lerobot_sbr.sim.metaworld_sim import MetaWorldTask  # noqa: E402

TASK = "pick-place-v3"
REPO_ID = "test/metaworld_pick_place"
# Two experts, one random and one recovery episode; 120 frames is enough for the expert (~60 frames) and
# for a recovery (<= 50 random frames, then the expert).
PLAIN = MetaWorldDataConfig(
    task=TASK, n_expert=2, n_imperfect=2, mix=("random", "recovery"), episode_length=120, image_size=0, seed=3
)
# The same two experts with two 32x32 cameras (the smallest size LeRobot's AV1 encoder takes).
CAMERAS = replace(PLAIN, n_imperfect=0, image_size=32, cameras=("corner2", "gripperPOV"))


def _load(root: Path):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset(REPO_ID, root=root)


def _column(ds, key: str) -> np.ndarray:
    return np.stack([np.asarray(v) for v in ds.hf_dataset[key]])


def _episodes(ds) -> np.ndarray:
    return np.asarray(ds.hf_dataset["episode_index"]).reshape(-1)


@pytest.fixture(scope="module")
def plain(tmp_path_factory) -> Path:
    """The state-only dataset of ``PLAIN``."""
    return write_metaworld_dataset(tmp_path_factory.mktemp("mw") / "plain", PLAIN, repo_id=REPO_ID).root


@pytest.fixture(scope="module")
def with_cameras(tmp_path_factory) -> Path:
    """The camera dataset of ``CAMERAS``."""
    return write_metaworld_dataset(tmp_path_factory.mktemp("mw") / "cams", CAMERAS, repo_id=REPO_ID).root


def test_dataset_loads_with_lerobot(plain):
    ds = _load(plain)
    labels = read_labels(plain)
    assert ds.num_episodes == 4
    assert ds.fps == 80
    assert ds.meta.features["observation.state"]["shape"] == (4,)
    assert ds.meta.features["observation.environment_state"]["shape"] == (35,)
    assert ds.meta.features["action"]["shape"] == (4,)
    assert not [k for k in ds.meta.features if k.startswith("observation.images.")]
    lengths = np.bincount(_episodes(ds))
    assert lengths.tolist() == [e["length"] for e in labels["episodes"]]
    assert [e["kind"] for e in labels["episodes"]] == ["expert", "expert", "random", "recovery"]
    item = ds[0]
    assert tuple(item["observation.state"].shape) == (4,)
    assert tuple(item["observation.environment_state"].shape) == (35,)
    assert ds.meta.tasks.index.tolist() == [labels["task_description"]]

    # Frame 0 is MetaWorld's reset observation of the episode's seed, split 4 + 35.
    sim = MetaWorldTask(TASK)
    try:
        obs = sim.reset(labels["episodes"][0]["init_seed"])
    finally:
        sim.close()
    frame0 = np.concatenate(
        [_column(ds, "observation.state")[0], _column(ds, "observation.environment_state")[0]]
    )
    np.testing.assert_array_equal(frame0, obs.astype(np.float32))


def test_success_flags_match_the_generator_rates(plain):
    ds = _load(plain)
    labels = read_labels(plain)
    success = _column(ds, "next.success").reshape(-1).astype(bool)
    episodes = _episodes(ds)
    last = [bool(success[episodes == i][-1]) for i in range(ds.num_episodes)]
    assert last == [e["success"] for e in labels["episodes"]]
    assert last[:2] == [True, True], "the scripted expert solves pick-place"
    assert last[2] is False, "random arm motion does not pick and place"
    rates = labels["success_rate"]
    assert rates["expert"] == {"episodes": 2, "successes": 2, "rate": 1.0}
    assert rates["random"] == {"episodes": 1, "successes": 0, "rate": 0.0}
    assert rates["recovery"]["successes"] == int(last[3])
    for episode in labels["episodes"]:  # successful episodes end post_success_frames after the success
        if episode["success"]:
            assert episode["length"] == episode["first_success_frame"] + PLAIN.post_success_frames + 1
        else:
            assert episode["length"] == PLAIN.episode_length
    # The random and recovery episodes start from other initial states than the experts, drawn alike.
    seeds = [e["init_seed"] for e in labels["episodes"]]
    assert len(set(seeds)) == len(seeds)


def test_same_seed_gives_identical_files_and_another_seed_does_not(plain, tmp_path):
    again = write_metaworld_dataset(tmp_path / "again", PLAIN, repo_id=REPO_ID).root
    assert tree_hashes(again) == tree_hashes(plain)
    other = write_metaworld_dataset(tmp_path / "other", replace(PLAIN, seed=4), repo_id=REPO_ID).root
    assert read_labels(other)["episodes"][0]["init_seed"] != read_labels(plain)["episodes"][0]["init_seed"]
    assert not np.array_equal(
        _column(_load(other), "observation.environment_state")[0],
        _column(_load(plain), "observation.environment_state")[0],
    )


@pytest.mark.slow
def test_camera_dataset_loads_and_cameras_do_not_change_rollouts(with_cameras, plain):
    ds = _load(with_cameras)
    for camera in CAMERAS.cameras:
        key = f"observation.images.{camera}"
        assert ds.meta.features[key]["dtype"] == "video"
        assert tuple(ds.meta.features[key]["shape"]) == (32, 32, 3)
        image = ds[5][key]
        assert tuple(image.shape) == (3, 32, 32)
        assert float(image.std()) > 0.01, f"{camera} frames are blank"
    # Same seed and episodes as the first two of the state-only dataset: identical states and actions.
    ref = _load(plain)
    n = len(ds.hf_dataset)
    for key in ("observation.state", "observation.environment_state", "action", "next.success"):
        np.testing.assert_array_equal(_column(ds, key), _column(ref, key)[:n])
    assert read_labels(with_cameras)["episodes"] == read_labels(plain)["episodes"][:2]


@pytest.mark.filterwarnings("ignore:Constant")  # MetaWorld's expert warns that its gains saturate
def test_env_observation_matches_the_dataset_layout_and_reports_success():
    config = replace(CAMERAS, cameras=("corner2",))
    seed = 12345
    sim = MetaWorldTask(TASK, config.episode_length, config.image_size, config.cameras)
    try:
        ep = generate_episode(sim, "expert", seed, np.random.default_rng(0), config)
    finally:
        sim.close()
    env_config = SbrMetaWorldEnvConfig(
        task=TASK, episode_length=config.episode_length, cameras="corner2", image_size=config.image_size
    )
    vec = env_config.create_envs(n_envs=1)[TASK][0]  # what lerobot-eval steps
    try:
        obs, _ = vec.reset(seed=[seed])
        assert vec.observation_space.contains(obs)
        np.testing.assert_array_equal(obs["agent_pos"][0], ep.state[0])
        np.testing.assert_array_equal(obs["environment_state"][0], ep.env_state[0])
        np.testing.assert_array_equal(obs["pixels"]["corner2"][0], ep.images["corner2"][0])
        np.testing.assert_array_equal(vec.envs[0].render(), ep.images["corner2"][0])
        # The scripted expert, fed the env's (float32) observations, succeeds; the env reports it where
        # lerobot-eval's rollout reads it (final_info) and the episode ends there.
        from metaworld.policies import SawyerPickPlaceV3Policy

        expert = SawyerPickPlaceV3Policy()
        steps, done = 0, False
        while not done:  # ends by episode_length at the latest
            full = np.concatenate([obs["agent_pos"][0], obs["environment_state"][0]]).astype(np.float64)
            obs, _, terminated, truncated, info = vec.step(expert.get_action(full)[None])
            steps, done = steps + 1, bool(terminated[0] or truncated[0])
        assert terminated[0] and not truncated[0]
        assert info["final_info"]["is_success"][0]
        assert abs(steps - 1 - ep.first_success_frame) <= 5
    finally:
        vec.close()


def test_env_type_parses_and_truncates_with_a_zero_policy():
    import draccus
    from lerobot.configs.eval import EvalPipelineConfig
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation

    args = [f"--env.type={ENV_TYPE}", f"--env.task={TASK}", "--env.episode_length=12", "--env.image_size=32"]
    cfg = draccus.parse(EvalPipelineConfig, args=[*args, "--policy.type=act", "--output_dir=unused"])
    assert isinstance(cfg.env, SbrMetaWorldEnvConfig)
    features = env_to_policy_features(cfg.env)
    assert {k: tuple(f.shape) for k, f in features.items()} == {
        "action": (4,),
        "observation.state": (4,),
        "observation.environment_state": (35,),
        "observation.images.corner2": (3, 32, 32),
        "observation.images.gripperPOV": (3, 32, 32),
    }
    envs = make_env(cfg.env, n_envs=2)
    vec = envs[TASK][0]
    try:
        obs, _ = vec.reset(seed=[0, 1])
        batch = preprocess_observation(obs)
        assert {k: tuple(v.shape) for k, v in batch.items()} == {
            k: (2, *f.shape) for k, f in features.items() if k != "action"
        }
        assert vec.call("_max_episode_steps") == (12, 12)
        for step in range(12):
            obs, _, terminated, truncated, info = vec.step(np.zeros((2, 4), np.float32))
            assert not terminated.any()
            assert truncated.all() == (step == 11)
        assert not info["final_info"]["is_success"].any()
    finally:
        vec.close()

    with pytest.raises(Exception) as bad_camera:  # draccus wraps the config's ValueError
        draccus.parse(EvalPipelineConfig, args=[*args, "--env.cameras=nope", "--policy.type=act"])
    causes, error = [], bad_camera.value
    while error is not None:
        causes.append(str(error))
        error = error.__cause__
    assert any("Unknown MetaWorld camera(s) ['nope']" in c for c in causes), causes
    state_only = draccus.parse(EvalPipelineConfig, args=[*args, "--env.cameras=none", "--policy.type=act"])
    assert set(env_to_policy_features(state_only.env)) == {
        "action",
        "observation.state",
        "observation.environment_state",
    }


@pytest.mark.slow
def test_lerobot_eval_runs_a_trivial_policy(tmp_path, monkeypatch):
    """lerobot-eval's own entry point (argv parsing included) with a from-scratch, tiny ACT policy."""
    from lerobot.scripts.lerobot_eval import eval_main

    out = tmp_path / "eval"
    argv = [
        "lerobot-eval",
        f"--env.type={ENV_TYPE}",
        f"--env.task={TASK}",
        "--env.episode_length=15",
        "--env.cameras=none",
        "--policy.type=act",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        "--policy.dim_model=16",
        "--policy.n_heads=2",
        "--policy.dim_feedforward=32",
        "--policy.n_encoder_layers=1",
        "--policy.n_decoder_layers=1",
        "--policy.use_vae=false",
        "--policy.chunk_size=5",
        "--policy.n_action_steps=5",
        "--eval.n_episodes=2",
        "--eval.batch_size=1",
        f"--output_dir={out}",
    ]
    monkeypatch.setattr(sys, "argv", argv)
    eval_main()
    info = json.loads((out / "eval_info.json").read_text())
    per_task = info["per_task"]
    assert [t["task_group"] for t in per_task] == [TASK]
    assert per_task[0]["metrics"]["successes"] == [False, False]
    assert info["overall"]["n_episodes"] == 2
    assert len(list((out / "videos").rglob("*.mp4"))) == 2


def test_plugin_discovery_registers_the_env_type():
    """What lerobot-eval does at start-up (register_third_party_plugins) makes ``sbr_metaworld`` known."""
    code = (
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "register_third_party_plugins()\n"
        "from lerobot.envs.configs import EnvConfig\n"
        f"assert {ENV_TYPE!r} in EnvConfig.get_known_choices(), sorted(EnvConfig.get_known_choices())\n"
    )
    result = subprocess.run(
        [str(VENV_BIN / "python"), "-c", code], capture_output=True, text=True, timeout=300
    )
    assert result.returncode == 0, result.stderr[-3000:]


def test_make_dataset_entry_point_and_errors(tmp_path, capsys):
    args = MakeDatasetConfig(
        generator=MetaWorldGenerator(
            task="push-v3", n_expert=1, n_imperfect=1, image_size=0, mix=["random"], episode_length=30
        ),
        output=MakeDatasetOutput(root=str(tmp_path / "push")),
    )
    assert make_metaworld(args) == 0
    printed = capsys.readouterr().out
    assert "lerobot_sbr/metaworld_push_v3" in printed and "random" in printed
    labels = json.loads((tmp_path / "push" / LABELS_FILE).read_text())
    assert labels["config"]["task"] == "push-v3" and labels["config"]["mix"] == ["random"]
    assert [e["length"] for e in labels["episodes"]] == [30, 30]
    with pytest.raises(SBRError, match="already exists"):
        make_metaworld(args)
    # ensure_metaworld_dataset keeps a dataset of the same config and regenerates one of another.
    same = MetaWorldDataConfig(
        task="push-v3", n_expert=1, n_imperfect=1, mix=("random",), episode_length=30, image_size=0, seed=0
    )
    before = tree_hashes(tmp_path / "push")
    labels_mtime = (tmp_path / "push" / LABELS_FILE).stat().st_mtime_ns
    assert ensure_metaworld_dataset(tmp_path / "push", same) == tmp_path / "push"
    assert (tmp_path / "push" / LABELS_FILE).stat().st_mtime_ns == labels_mtime
    ensure_metaworld_dataset(tmp_path / "push", replace(same, seed=1))
    assert read_labels(tmp_path / "push")["config"]["seed"] == 1
    assert tree_hashes(tmp_path / "push") != before

    for bad, message in [
        (replace(PLAIN, task="pick-place-v9"), "Unknown MetaWorld task"),
        (replace(PLAIN, image_size=24), "--image-size must be 0"),
        (replace(PLAIN, image_size=32, cameras=("front",)), "Unknown MetaWorld camera"),
        (replace(PLAIN, image_size=32, cameras=()), "--cameras is empty"),
        (replace(PLAIN, n_expert=0, n_imperfect=0), "at least one episode"),
        (replace(PLAIN, mix=("sloppy",)), "Unknown episode kind"),
    ]:
        with pytest.raises(SBRError, match=message):
            write_metaworld_dataset(tmp_path / "bad", bad)
        assert not (tmp_path / "bad").exists()
    assert parse_mix(["noisy_0.3,random", "noisy_2"]) == ("noisy_0.3", "random", "noisy_2")
    for bad_mix, message in [([""], "empty"), (["expert"], "imperfect kinds"), (["noisy_-1"], "positive")]:
        with pytest.raises(SBRError, match=message):
            parse_mix(bad_mix)


def test_detour_steers_to_another_goal_then_to_the_true_one():
    """``detour``: the expert on another seed's goal before the hand-over, on the true goal from it on."""
    sim = MetaWorldTask(TASK)
    plan = plan_kind(sim, "detour", 11, np.random.default_rng(0), PLAIN)
    low, high = PLAIN.recovery_handover
    assert low <= plan.handover <= high and plan.params["handover_frame"] == plan.handover
    obs = sim.reset(11)
    assert np.linalg.norm(plan.steered_goal - obs[-3:]) >= PLAIN.min_goal_shift - 1e-9
    controller = KindController(sim, plan, np.random.default_rng(1))
    steered = obs.copy()
    steered[-3:] = plan.steered_goal
    for t, seen in ((plan.handover - 1, steered), (plan.handover, obs)):
        expected = np.clip(sim.expert_action(seen), -1, 1)
        np.testing.assert_allclose(controller.action(t, obs), expected, atol=1e-6)
    assert "detour" not in PLAIN.mix and "detour" in KINDS  # opt-in: the default mix is unchanged


@pytest.mark.parametrize("task", ["pick-place-v3", "peg-insert-side-v3"])
def test_expert_policy_of_tasks_whose_policy_names_differ(task):
    """MetaWorld's policy map, not a name built from the task: peg-insert-side's policy is 'PegInsertion'."""
    from lerobot_sbr.sim.metaworld_sim import expert_policy

    policy = expert_policy(task)
    assert hasattr(policy, "get_action")


def test_expert_policy_of_unknown_task_names_the_choices():
    from lerobot_sbr.errors import SBRError
    from lerobot_sbr.sim.metaworld_sim import expert_policy

    with pytest.raises(SBRError, match="no scripted policy for 'no-task-v3'.*pick-place-v3"):
        expert_policy("no-task-v3")
