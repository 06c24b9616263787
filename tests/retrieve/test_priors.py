"""Retrieving from several datasets (``--prior-repo-id``): sources recorded per frame, checked features,
``--camera-map``/``--joint-map``, and a six-dataset output that ``lerobot-train`` and ``inspect`` take."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import FAST_ARGS, Toy, tree_hashes, write_dataset
from train_cli import lerobot_train, model_dir, output

from lerobot_sbr.constants import SOURCE_DATASET_KEY, SOURCE_EPISODE_KEY, SOURCE_FRAME_KEY, STEP_KEY
from lerobot_sbr.sim.toy_reach import TASK, ToyReachConfig, episode_arrays, generate_episode, toy_features

CAMERA = "observation.images.top"
KINDS = ["noisy", "random", "recovery", "wrong_goal", "expert", "failed_grasp"]


def _toy_dataset(
    root: Path, repo_id: str, seed: int, rename: dict[str, str] | None = None, tasks=None, **names
) -> Toy:
    """Six toy-reach episodes of 30 frames with the 32x32 camera and the toy task (``tasks``: one per
    episode); ``rename`` renames features (a camera under another key), ``names`` replaces per-dimension
    names (``observation__state=[...]``)."""
    rng = np.random.default_rng(seed)
    config = ToyReachConfig(episode_length=30, image_size=32)
    rename = rename or {}
    features = {rename.get(k, k): v for k, v in toy_features(32).items()}
    for key, value in names.items():
        features[key.replace("__", ".")] = {**features[key.replace("__", ".")], "names": value}
    episodes = []
    for kind, task in zip(KINDS, tasks or [TASK] * len(KINDS), strict=True):
        arrays = episode_arrays(generate_episode(kind, rng, config))
        episodes.append((task, {rename.get(k, k): v for k, v in arrays.items()}))
    write_dataset(root, repo_id, features, episodes)
    return Toy(repo_id, root, tree_hashes(root))


@pytest.fixture(scope="session")
def priors(tmp_path_factory) -> list[Toy]:
    """Five prior datasets with the features of ``toy_video`` (other seeds)."""
    base = tmp_path_factory.mktemp("priors")
    return [_toy_dataset(base / f"prior{i}", f"lab/prior{i}", seed=10 + i) for i in range(1, 6)]


def _prior_args(priors: list[Toy]) -> list[str]:
    return ["--prior-repo-id", *(p.repo_id for p in priors), "--prior-root", *(str(p.root) for p in priors)]


def _retrieve(cli, main: Toy, out: Path, extra: list) -> tuple:
    result = cli(
        ["retrieve", *main.args(), "--expert-episodes", "0-2", "--delta", "0.9", *FAST_ARGS,
         "--output-root", out, "--output-repo-id", f"test/{out.name}", *extra]
    )  # fmt: skip
    return result, (json.loads((out / "sbr_report.json").read_text()) if result.rc == 0 else None)


@pytest.fixture(scope="session")
def two_dataset_run(cli, toy_video, priors, camera_args, tmp_path_factory):
    out = tmp_path_factory.mktemp("two_datasets") / "out"
    result, report = _retrieve(cli, toy_video, out, [*_prior_args(priors[:1]), *camera_args])
    assert result.rc == 0, result.err
    return out, report, result


@pytest.fixture(scope="session")
def six_dataset_run(cli, toy_video, priors, camera_args, tmp_path_factory):
    out = tmp_path_factory.mktemp("six_datasets") / "out"
    result, report = _retrieve(cli, toy_video, out, [*_prior_args(priors), *camera_args])
    assert result.rc == 0, result.err
    return out, report, result


def _output_columns(root: Path) -> dict[str, np.ndarray]:
    from lerobot.datasets import LeRobotDataset

    keys = [SOURCE_DATASET_KEY, SOURCE_EPISODE_KEY, SOURCE_FRAME_KEY, STEP_KEY, "episode_index"]
    hf = LeRobotDataset("test/out", root=root).hf_dataset.with_format("numpy", columns=keys)[:]
    return {k: np.asarray(hf[k]).reshape(-1) for k in keys}


def test_two_datasets_record_where_every_frame_comes_from(two_dataset_run, toy_video, priors):
    out, report, result = two_dataset_run
    assert [(s["index"], s["name"], s["role"], s["repo_id"]) for s in report["sources"]] == [
        (0, "main", "main", toy_video.repo_id),
        (1, "p1", "prior", priors[0].repo_id),
    ]
    by_source = report["retrieved_by_source"]
    assert by_source["p1"]["imperfect_frames"] == 6 * 30 and by_source["main"]["imperfect_frames"] == 7 * 30
    assert by_source["p1"]["retrieved"] > 0, by_source
    assert "Retrieved frames by dataset: main" in result.out
    columns = _output_columns(out)
    for seg in report["segments"]:
        rows = columns["episode_index"] == seg["output_episode"]
        assert set(columns[SOURCE_DATASET_KEY][rows]) == {seg["source"]}
        assert set(columns[SOURCE_EPISODE_KEY][rows]) == {seg["source_episode"]}
        assert seg["source_name"] == report["sources"][seg["source"]]["name"]
    experts = columns[STEP_KEY] == -1
    assert set(columns[SOURCE_DATASET_KEY][experts]) == {0}
    assert report["per_source_episode"]["p1:0"]["frames"] == 30
    assert tree_hashes(priors[0].root) == priors[0].hashes  # the prior is only read


def test_prior_frames_are_the_prior_datasets_frames(two_dataset_run, priors):
    from lerobot.datasets import LeRobotDataset

    out, report, _ = two_dataset_run
    seg = next(s for s in report["segments"] if s["source"] == 1)
    written, prior = (
        LeRobotDataset("test/out", root=out),
        LeRobotDataset(priors[0].repo_id, root=priors[0].root),
    )
    first_out = written.meta.episodes[seg["output_episode"]]["dataset_from_index"]
    first_prior = prior.meta.episodes[seg["source_episode"]]["dataset_from_index"] + seg["start"]
    for offset in (0, seg["end"] - seg["start"]):
        a, b = written[first_out + offset], prior[first_prior + offset]
        for key in ("observation.state", "action", CAMERA):
            np.testing.assert_allclose(a[key].numpy(), b[key].numpy(), atol=1e-6, err_msg=key)


def _train_two_steps(out: Path, tmp_path: Path) -> Path:
    run_dir = tmp_path / "train"
    proc = lerobot_train(
        ["--policy.type=baku_sbr", "--policy.device=cpu", "--policy.push_to_hub=false",
         "--policy.n_layers=1", "--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64",
         "--policy.token_dim=32", f"--dataset.repo_id=test/{out.name}", f"--dataset.root={out}",
         "--steps=2", "--save_freq=2", "--batch_size=4", f"--output_dir={run_dir}"],
        cwd=tmp_path,
    )  # fmt: skip
    assert proc.returncode == 0, output(proc)
    assert "SBR weights from" in proc.stdout + proc.stderr
    return model_dir(run_dir, 2) / "model.safetensors"


def test_two_datasets_train_with_lerobot_train_and_inspect(two_dataset_run, cli, tmp_path):
    out, report, _ = two_dataset_run
    rrd = tmp_path / "two.rrd"
    result = cli(["inspect", str(out), "--save", str(rrd), "--episodes", "p1:0-5"])
    assert result.rc == 0, result.err
    assert "p1_ep000" in result.out and rrd.stat().st_size > 10_000
    assert _train_two_steps(out, tmp_path).is_file()


def test_six_datasets_train_with_lerobot_train_and_inspect(six_dataset_run, cli, tmp_path):
    out, report, _ = six_dataset_run
    assert [s["name"] for s in report["sources"]] == ["main", "p1", "p2", "p3", "p4", "p5"]
    assert len(report["retrieved_by_source"]) == 6
    assert {s["source"] for s in report["segments"]} - {0}, "nothing retrieved from a prior"
    prior_segment = next(s for s in report["segments"] if s["source"] > 0)
    selection = f"{prior_segment['source_name']}:{prior_segment['source_episode']},0"
    rrd = tmp_path / "six.rrd"
    result = cli(["inspect", str(out), "--save", str(rrd), "--episodes", selection])
    assert result.rc == 0, result.err
    assert rrd.stat().st_size > 10_000
    assert f"{prior_segment['source_name']}_ep{prior_segment['source_episode']:03d}" in result.out
    assert _train_two_steps(out, tmp_path).is_file()


def test_a_prior_of_another_robot_fails_naming_it(cli, toy_video, experts_plain, tmp_path):
    result, _ = _retrieve(
        cli,
        toy_video,
        tmp_path / "out",
        ["--prior-repo-id", experts_plain.repo_id, "--prior-root", experts_plain.root],
    )
    assert result.rc == 2
    assert "prior dataset p1" in result.err and experts_plain.repo_id in result.err
    assert f"only in main ['{CAMERA}']" in result.err and "Traceback" not in result.err
    assert not (tmp_path / "out").exists()


def test_a_prior_at_another_fps_fails(cli, toy_plain, experts_plain_20fps, tmp_path):
    result, _ = _retrieve(cli, toy_plain, tmp_path / "out", _prior_args([experts_plain_20fps]))
    assert result.rc == 2 and "runs at 20 fps and the main one at 10 fps" in result.err, result.err


def test_a_camera_named_otherwise_needs_and_takes_camera_map(cli, toy_video, camera_args, tmp_path):
    prior = _toy_dataset(
        tmp_path / "wrist", "lab/wrist", seed=21, rename={CAMERA: "observation.images.wrist"}
    )
    result, _ = _retrieve(cli, toy_video, tmp_path / "out", [*_prior_args([prior]), *camera_args])
    assert result.rc == 2 and "--camera-map" in result.err and "observation.images.wrist" in result.err
    out = tmp_path / "mapped"
    result, report = _retrieve(
        cli, toy_video, out, [*_prior_args([prior]), "--camera-map", "wrist=top", *camera_args]
    )
    assert result.rc == 0, result.err
    assert report["sources"][1]["camera_map"] == {CAMERA: "observation.images.wrist"}
    seg = next((s for s in report["segments"] if s["source"] == 1), None)
    assert seg is not None, report["retrieved_by_source"]
    from lerobot.datasets import LeRobotDataset

    written, source = LeRobotDataset("test/mapped", root=out), LeRobotDataset(prior.repo_id, root=prior.root)
    a = written[written.meta.episodes[seg["output_episode"]]["dataset_from_index"]]
    b = source[source.meta.episodes[seg["source_episode"]]["dataset_from_index"] + seg["start"]]
    np.testing.assert_allclose(a[CAMERA].numpy(), b["observation.images.wrist"].numpy(), atol=1e-6)


def test_joints_named_otherwise_need_and_take_joint_map(cli, toy_plain, tmp_path):
    names = ["j0", "j1", "j2"]
    prior = _toy_dataset(tmp_path / "joints", "lab/joints", seed=22, observation__state=names)
    result, _ = _retrieve(cli, toy_plain, tmp_path / "out", _prior_args([prior]))
    assert result.rc == 2, result.err
    assert "observation.images.top" in result.err  # toy_plain has no camera: both differences are named
    plain = tmp_path / "plain_joints"
    _drop_camera(prior.root, plain)
    prior = Toy("lab/joints_plain", plain, tree_hashes(plain))
    result, _ = _retrieve(cli, toy_plain, tmp_path / "out2", _prior_args([prior]))
    assert result.rc == 2 and "observation.state (names)" in result.err and "--joint-map" in result.err
    mapping = ["j0=hand_x", "j1=hand_y", "j2=gripper"]
    result, report = _retrieve(
        cli, toy_plain, tmp_path / "out3", [*_prior_args([prior]), "--joint-map", *mapping]
    )
    assert result.rc == 0, result.err
    assert report["retrieved_by_source"]["p1"]["imperfect_frames"] == 6 * 30


def _drop_camera(root: Path, target: Path) -> None:
    """A copy of the dataset at ``root`` without its camera, written anew with LeRobot's writer."""
    from lerobot.datasets import LeRobotDataset

    dataset = LeRobotDataset("lab/joints", root=root)
    features = {k: dict(v) for k, v in dataset.meta.features.items() if k in toy_features(0)}
    columns = dataset.hf_dataset.with_format("numpy", columns=[*features, "episode_index"])[:]
    episodes = []
    for ep in range(dataset.meta.total_episodes):
        rows = np.asarray(columns["episode_index"]).reshape(-1) == ep
        task = dataset.meta.episodes[ep]["tasks"][0]
        episodes.append((task, {k: np.asarray(columns[k])[rows] for k in features}))
    for ft in features.values():
        ft["shape"] = tuple(ft["shape"])
    write_dataset(target, "lab/joints_plain", features, episodes)


def test_prior_flags_are_checked_before_any_work(cli, toy_plain, tmp_path):
    bad_roots = ["--prior-repo-id", "lab/a", "lab/b", "--prior-root", str(tmp_path)]
    result, _ = _retrieve(cli, toy_plain, tmp_path / "out", bad_roots)
    assert result.rc == 2 and "--priors.roots gives 1 folder(s) for 2 --priors.repo_ids" in result.err
    itself = ["--prior-repo-id", toy_plain.repo_id, "--prior-root", str(toy_plain.root)]
    result, _ = _retrieve(cli, toy_plain, tmp_path / "out", itself)
    assert result.rc == 2 and "is the source or expert dataset itself" in result.err
    result, _ = _retrieve(
        cli, toy_plain, tmp_path / "out", [*_prior_args([Toy("lab/x", tmp_path / "nope", {})])]
    )
    assert result.rc == 2 and "--priors.roots (--prior-root): Dataset folder" in result.err
    assert "does not exist" in result.err
    result, _ = _retrieve(cli, toy_plain, tmp_path / "out", ["--camera-map", "wrist"])
    assert result.rc == 2 and "--dataset.camera_map takes OTHER=MAIN pairs" in result.err


def test_priors_alone_when_every_source_episode_is_expert(cli, experts_plain, priors, tmp_path):
    plain = tmp_path / "plain_prior"
    _drop_camera(priors[0].root, plain)
    prior = Toy("lab/joints_plain", plain, tree_hashes(plain))
    result, report = _retrieve(cli, experts_plain, tmp_path / "out", _prior_args([prior]))
    assert result.rc == 0, result.err
    assert report["imperfect_episodes"] == [] and set(report["retrieved_by_source"]) == {"p1"}
    assert all(s["source"] == 1 for s in report["segments"])


def test_prior_tasks_keep_the_experts_task_by_default(cli, toy_video, camera_args, tmp_path):
    other = "stack the blocks"
    prior = _toy_dataset(tmp_path / "mixed", "lab/mixed", seed=23, tasks=[other, TASK] * 3)
    kept = {}
    for rule in (None, ["all"], [other]):
        out = tmp_path / f"out_{'default' if rule is None else rule[0].replace(' ', '_')}"
        extra = [] if rule is None else ["--prior-tasks", *rule]
        result, report = _retrieve(cli, toy_video, out, [*_prior_args([prior]), *camera_args, *extra])
        assert result.rc == 0, result.err
        kept[str(rule)] = report["sources"][1]["episodes_used"]
        used = {int(k.split(":")[1]) for k in report["per_source_episode"] if k.startswith("p1:")}
        assert len(used) == kept[str(rule)]
        assert report["retrieved_by_source"]["p1"]["imperfect_frames"] == 30 * len(used)
    assert kept == {"None": 3, "['all']": 6, "['stack the blocks']": 3}
    rrd = tmp_path / "mixed.rrd"
    result = cli(["inspect", str(tmp_path / "out_default"), "--save", str(rrd), "--episodes", "p1:1,p1:3"])
    assert result.rc == 0, result.err  # a prior whose other-task episodes were left out still opens
    result = cli(["inspect", str(tmp_path / "out_default"), "--save", str(rrd), "--episodes", "p1:0"])
    assert result.rc == 2 and "p1:0" in result.err


def test_only_other_task_priors_for_an_all_expert_source_say_what_to_do(cli, experts_plain, tmp_path):
    plain = tmp_path / "plain"
    _drop_camera(_toy_dataset(tmp_path / "other", "lab/other", seed=24, tasks=["other"] * 6).root, plain)
    result, _ = _retrieve(cli, experts_plain, tmp_path / "out", _prior_args([Toy("lab/o", plain, {})]))
    assert result.rc == 2 and "--priors.tasks=[all]" in result.err, result.err
    result, _ = _retrieve(cli, experts_plain, tmp_path / "out", ["--prior-tasks", "all", "same"])
    assert result.rc == 2 and "not a mix" in result.err


def test_an_expert_dataset_and_a_prior_together(cli, toy_plain, experts_plain, priors, tmp_path):
    plain = tmp_path / "plain_prior"
    _drop_camera(priors[1].root, plain)
    extra = ["--expert-repo-id", experts_plain.repo_id, "--expert-root", experts_plain.root]
    extra += _prior_args([Toy("lab/plain_prior", plain, {})])
    result = cli(
        [
            "retrieve",
            *toy_plain.args(),
            "--delta",
            "0.9",
            *FAST_ARGS,
            "--output-root",
            tmp_path / "out",
            *extra,
        ]
    )
    assert result.rc == 0, result.err
    report = json.loads((tmp_path / "out" / "sbr_report.json").read_text())
    assert [(s["index"], s["name"], s["role"]) for s in report["sources"]] == [
        (0, "main", "main"),
        (1, "expert", "expert"),
        (2, "p1", "prior"),
    ]
    assert set(report["retrieved_by_source"]) == {"main", "p1"}  # the expert dataset is only experts
    columns = _output_columns(tmp_path / "out")
    assert set(columns[SOURCE_DATASET_KEY][columns[STEP_KEY] == -1]) == {1}
    assert {s["source"] for s in report["segments"]} <= {0, 2}
    assert {e["source"] for e in report["expert_output_episodes"]} == {"expert"}
