"""Bad input to `lerobot-sbr retrieve`: exit code 2, a message that names the problem and the fix, and no
output or staging folder left behind (and the source dataset untouched)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from conftest import Toy, leftovers, toy_episodes, tree_hashes, write_dataset

from lerobot_sbr.sim.toy_reach import TASK, toy_features

CAMERA = "observation.images.top"


def assert_fails(result, *words: str) -> None:
    """Exit code 2 and an error line on stderr holding every word (case-insensitive)."""
    assert result.rc == 2, (result.rc, result.out, result.err)
    assert "lerobot-sbr retrieve: error:" in result.err
    message = result.err.lower()
    missing = [w for w in words if w.lower() not in message]
    assert not missing, f"{missing} not in: {result.err}"
    assert "Wrote" not in result.out


def retrieve(cli, fast_args, source: Toy, out, *args):
    return cli(["retrieve", *source.args(), *args, "--output-root", out, *fast_args])


def assert_nothing_written(out, *sources: Toy) -> None:
    assert leftovers(out) == [], leftovers(out)
    for source in sources:
        assert tree_hashes(source.root) == source.hashes


# ------------------------------------------------------------------------------------------------------
# Argument errors on a good dataset
# ------------------------------------------------------------------------------------------------------

EXPERTS = ["--expert-episodes", "0-2"]
ARG_CASES = {
    "unknown episode indices": (["--expert-episodes", "0-2,50,51"], ["[50, 51]", "does not have", "0-9"]),
    "unreadable episode list": (["--expert-episodes", "0-two"], ["cannot read episode list", "0-19,25"]),
    "unknown task": (
        ["--expert-task", "fly to the moon"],
        ["no episode has the task", "fly to the moon", TASK],
    ),
    "every episode expert (task)": (["--expert-task", TASK], ["all 10 episodes are expert", "select fewer"]),
    "every episode expert (indices)": (["--expert-episodes", "0-9"], ["all 10 episodes are expert", "fewer"]),
    "no expert rule": ([], ["exactly one of", "--expert-episodes", "--expert-task", "--expert-repo-id"]),
    "two expert rules": ([*EXPERTS, "--expert-task", TASK], ["exactly one of"]),
    "unknown success key": (
        ["--expert-success-key", "next.done"],
        ["next.done", "not a feature", "next.success"],
    ),
    "expert root without repo id": (
        [*EXPERTS, "--expert-root", "/nowhere"],
        ["--expert-root needs --expert-repo-id"],
    ),
    "delta 1.0": ([*EXPERTS, "--delta", "1.0"], ["--search.delta", "[0, 1)", "got 1.0"]),
    "delta -0.1": ([*EXPERTS, "--delta", "-0.1"], ["--search.delta", "[0, 1)", "got -0.1"]),
    "several deltas without dry run": ([*EXPERTS, "--delta", "0.9", "0.95"], ["only allowed with --dry-run"]),
    "K=0": ([*EXPERTS, "--k", "0"], ["--search.k", ">= 1", "got 0"]),
    "gamma 0": ([*EXPERTS, "--gamma", "0"], ["--search.gamma", "(0, 1]", "got 0"]),
    "gamma 1.5": ([*EXPERTS, "--gamma", "1.5"], ["--search.gamma", "(0, 1]", "got 1.5"]),
    "negative context": ([*EXPERTS, "--context-after", "-1"], ["--output.context_after", ">= 0"]),
    # Engine configs name their parameter (ParameterError); the command names the flag that sets it.
    "lambda 2": ([*EXPERTS, "--lam", "2"], ["--encoder.lam", "(0, 1]", "got 2.0"]),
    "no world-model batch": ([*EXPERTS, "--wm-batch-size", "0"], ["--encoder.batch_size", ">= 1", "got 0"]),
    "negative horizon": ([*EXPERTS, "--horizon", "-1"], ["--encoder.horizon", ">= 0"]),
    "ilid threshold 1.5": (
        [*EXPERTS, "--method", "ilid", "--ilid-threshold", "1.5"],
        ["--method.threshold", "(0, 1)", "got 1.5"],
    ),
}


@pytest.mark.parametrize("case", list(ARG_CASES))
def test_bad_arguments(cli, fast_args, toy_plain, tmp_path, case):
    args, words = ARG_CASES[case]
    out = tmp_path / "out"
    assert_fails(retrieve(cli, fast_args, toy_plain, out, *args), *words)
    assert_nothing_written(out, toy_plain)


def _config_file(tmp_path, values: dict):
    path = tmp_path / "retrieve.json"
    path.write_text(json.dumps(values))
    return path


def test_flags_win_over_the_config_file(tmp_path):
    from lerobot_sbr.retrieve.command import parse_config

    flat = {"repo_id": "me/data", "k": 3, "delta": 0.9, "no_progress": True, "wm_steps": 7, "seed": 4}
    nested = {
        "dataset": {"repo_id": "me/data"},
        "search": {"k": 3, "delta": 0.9},
        "output": {"progress": False},
        "encoder": {"type": "world_model", "steps": 7},
        "seed": 4,
    }
    for values in (flat, nested):  # the old flat file and the config tree's own layout
        config = _config_file(tmp_path, {**values, "expert_episodes": "0"} if values is flat else values)
        for flags in (["--k", "5", "--seed", "0"], ["--search.k=5", "--seed=0"]):
            argv = ["--config", str(config), *flags] + ([] if values is flat else ["--expert-episodes", "0"])
            opts = parse_config(argv)
            opts.validate()
            assert (opts.dataset.repo_id, opts.search.k, opts.search.delta) == ("me/data", 5, 0.9)
            assert opts.output.progress is False and opts.seed == 0
            assert (opts.encoder.steps, opts.encoder.horizon) == (7, 5)
            assert opts.image_options.progress is False and opts.image_options.device == opts.device == "cpu"


@pytest.mark.parametrize(
    ("values", "words"),
    [
        ({"repo_id": "me/data", "deltas": [0.9]}, ["unknown key 'deltas'", "flag names"]),
        ({"repo_id": "me/data", "config": "other.json"}, ["unknown key 'config'"]),
        (["not", "an", "object"], ["json object"]),
    ],
)
def test_bad_config_file(cli, tmp_path, values, words):
    result = cli(["retrieve", "--config", _config_file(tmp_path, values)])
    assert_fails(result, "--config", *words)


def test_unreadable_config_file(cli, tmp_path):
    assert_fails(cli(["retrieve", "--config", tmp_path / "missing.json"]), "cannot read --config")


def test_cuda_device_without_a_gpu(cli, fast_args, toy_plain, tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a GPU")
    out = tmp_path / "out"
    result = retrieve(cli, fast_args, toy_plain, out, *EXPERTS, "--device", "cuda")
    assert_fails(result, "--device cuda", "no GPU", "--device cpu")
    assert_nothing_written(out, toy_plain)


CAMERA_CASES = {
    "missing R3M weights file": (
        ["--r3m-weights", "/nowhere/r3m.bin"],
        ["/nowhere/r3m.bin", "does not exist", "--image-features scratch"],
    ),
    "unknown camera": (["--image-features", "scratch", "--cameras", "side"], ["--cameras", "'side'", CAMERA]),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CAMERA_CASES))
def test_bad_camera_arguments(cli, fast_args, toy_video, tmp_path, case):
    args, words = CAMERA_CASES[case]
    out = tmp_path / "out"
    assert_fails(retrieve(cli, fast_args, toy_video, out, *EXPERTS, "--delta", "0.9", *args), *words)
    assert_nothing_written(out, toy_video)


def test_camera_features_without_cameras(cli, fast_args, toy_plain, tmp_path):
    out = tmp_path / "out"
    result = retrieve(cli, fast_args, toy_plain, out, *EXPERTS, "--image-features", "scratch")
    assert_fails(result, "needs cameras", "--image-features none")
    assert_nothing_written(out, toy_plain)


def test_output_exists_without_force(cli, fast_args, toy_plain, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    result = retrieve(cli, fast_args, toy_plain, out, *EXPERTS, "--delta", "0.9")
    assert_fails(result, "already exists", "--force", str(out))
    assert [p.name for p in out.iterdir()] == ["mine.txt"]
    assert (out / "mine.txt").read_text() == "keep me"
    assert leftovers(out) == [out]


@pytest.mark.parametrize("force", [False, True])
def test_output_equal_to_input(cli, fast_args, toy_plain, force):
    result = retrieve(cli, fast_args, toy_plain, toy_plain.root, *EXPERTS, *(["--force"] if force else []))
    assert_fails(result, "would overwrite the input", "--output-root")
    assert tree_hashes(toy_plain.root) == toy_plain.hashes
    assert not list(toy_plain.root.parent.glob(".toy.*"))


def test_missing_root_folder(cli, fast_args, tmp_path):
    missing = Toy("lerobot_sbr/missing", tmp_path / "no_such_dataset", {})
    result = retrieve(cli, fast_args, missing, tmp_path / "out", *EXPERTS)
    assert_fails(result, "does not exist", str(missing.root), "--root")
    assert_nothing_written(tmp_path / "out")
    assert not missing.root.exists()


def test_root_folder_that_is_not_a_dataset(cli, fast_args, tmp_path):
    empty = Toy("lerobot_sbr/empty", tmp_path / "empty", {})
    empty.root.mkdir()
    result = retrieve(cli, fast_args, empty, tmp_path / "out", *EXPERTS)
    assert_fails(result, "not a LeRobotDataset", "info.json", "--root")
    assert_nothing_written(tmp_path / "out")


# ------------------------------------------------------------------------------------------------------
# Expert datasets that do not match
# ------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_expert_dataset_with_other_features(cli, fast_args, toy_video, experts_plain, tmp_path):
    out = tmp_path / "out"
    result = retrieve(
        cli,
        fast_args,
        toy_video,
        out,
        "--expert-repo-id",
        experts_plain.repo_id,
        "--expert-root",
        experts_plain.root,
    )
    assert_fails(result, "does not match the main dataset's features", "only in main", CAMERA, "same robot")
    assert_nothing_written(out, toy_video, experts_plain)


def test_expert_dataset_with_other_fps(cli, fast_args, toy_plain, experts_plain_20fps, tmp_path):
    out = tmp_path / "out"
    experts = experts_plain_20fps
    result = retrieve(
        cli, fast_args, toy_plain, out, "--expert-repo-id", experts.repo_id, "--expert-root", experts.root
    )
    assert_fails(result, "20 fps", "10 fps", "resample")
    assert_nothing_written(out, toy_plain, experts)


# ------------------------------------------------------------------------------------------------------
# Datasets SBR cannot use
# ------------------------------------------------------------------------------------------------------


def _small_dataset(root, repo_id, drop: str | None = None, nan_at: tuple[int, int] | None = None) -> Toy:
    """4 toy episodes of 20 frames (2 expert); without feature ``drop``; a NaN state at (episode, frame)."""
    episodes = toy_episodes(["expert", "expert", "noisy", "random"], length=20)
    if nan_at is not None:
        ep, frame = nan_at
        episodes[ep]["observation.state"] = episodes[ep]["observation.state"].copy()
        episodes[ep]["observation.state"][frame, 1] = np.nan
    features = {k: v for k, v in toy_features(0).items() if k != drop}
    episodes = [{k: v for k, v in ep.items() if k != drop} for ep in episodes]
    write_dataset(root, repo_id, features, [(TASK, ep) for ep in episodes])
    return Toy(repo_id, root, tree_hashes(root))


@pytest.mark.parametrize("feature", ["observation.state", "action"])
def test_missing_state_or_action(cli, fast_args, tmp_path, feature):
    source = _small_dataset(tmp_path / "src", "lerobot_sbr/no_feature", drop=feature)
    result = retrieve(cli, fast_args, source, tmp_path / "out", "--expert-episodes", "0-1")
    assert_fails(result, f"no '{feature}' feature", "--dataset.feature_map=[", f"={feature}]")
    assert_nothing_written(tmp_path / "out", source)


def test_nan_in_states(cli, fast_args, tmp_path):
    source = _small_dataset(tmp_path / "src", "lerobot_sbr/nan", nan_at=(3, 7))
    result = retrieve(cli, fast_args, source, tmp_path / "out", "--expert-episodes", "0-1")
    assert_fails(result, "'observation.state' holds NaN", "episode(s) [3]", "frame 7", "delete_episodes")
    assert_nothing_written(tmp_path / "out", source)


def test_dataset_that_is_not_v3(cli, fast_args, toy_plain, copy_dataset, tmp_path):
    source = copy_dataset(toy_plain)
    info_path = source.root / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["codebase_version"] = "v2.1"
    info_path.write_text(json.dumps(info, indent=4))
    source.hashes = tree_hashes(source.root)
    result = retrieve(cli, fast_args, source, tmp_path / "out", *EXPERTS)
    assert_fails(result, "v2.1", "v3", "convert_dataset_v21_to_v30")
    assert_nothing_written(tmp_path / "out", source)


def test_corrupt_info_json(cli, fast_args, toy_plain, copy_dataset, tmp_path):
    source = copy_dataset(toy_plain)
    info_path = source.root / "meta" / "info.json"
    info_path.write_text(info_path.read_text()[:100])
    source.hashes = tree_hashes(source.root)
    result = retrieve(cli, fast_args, source, tmp_path / "out", *EXPERTS)
    assert_fails(result, "info.json", "corrupt")
    assert_nothing_written(tmp_path / "out", source)


def _truncate_data_file(source: Toy):
    path = next(iter(sorted((source.root / "data").rglob("*.parquet"))))
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    source.hashes = tree_hashes(source.root)
    return path


def test_truncated_data_file(cli, fast_args, toy_plain, copy_dataset, tmp_path):
    source = copy_dataset(toy_plain)
    path = _truncate_data_file(source)
    result = retrieve(cli, fast_args, source, tmp_path / "out", *EXPERTS)
    assert_fails(result, "is corrupt", str(path.relative_to(source.root)), str(source.root), "re-download")
    assert_nothing_written(tmp_path / "out", source)


@pytest.mark.slow
def test_truncated_video_file_leaves_no_staging_and_keeps_the_old_output(
    cli, fast_args, toy_video, copy_dataset, tmp_path
):
    """Videos are decoded while the output is written: the failure comes mid-write, inside the staging
    folder, and even with --force the existing output must stay as it was."""
    source = copy_dataset(toy_video)
    video = next(iter(sorted((source.root / "videos").rglob("*.mp4"))))
    video.write_bytes(video.read_bytes()[: video.stat().st_size // 3])
    source.hashes = tree_hashes(source.root)
    out = tmp_path / "out"
    out.mkdir()
    (out / "mine.txt").write_text("keep me")
    # Without camera features in the state the videos are first decoded by the writer.
    result = retrieve(
        cli, fast_args, source, out, *EXPERTS, "--delta", "0.9", "--force", "--image-features", "none"
    )
    assert_fails(result, video.name, "is corrupt (truncated")  # found by the layout check, before writing
    assert [p.name for p in out.iterdir()] == ["mine.txt"]
    assert leftovers(out) == [out]
    assert tree_hashes(source.root) == source.hashes


def test_source_that_is_already_a_retrieval_output(cli, fast_args, toy_plain, tmp_path):
    first = retrieve(cli, fast_args, toy_plain, tmp_path / "first", *EXPERTS, "--delta", "0.9")
    assert first.rc == 0, first.err
    output = Toy(f"{toy_plain.repo_id}_sbr", tmp_path / "first", tree_hashes(tmp_path / "first"))
    out = tmp_path / "second"
    result = retrieve(cli, fast_args, output, out, *EXPERTS, "--delta", "0.9")
    assert_fails(result, "already has SBR columns", "original dataset")
    assert_nothing_written(out, output)


@pytest.fixture(scope="module")
def constant_imperfect(tmp_path_factory) -> Toy:
    """2 expert episodes and 2 imperfect ones that stand still, each at its own state: one of them is within
    any radius of the expert set, the other outside it, and no frame has a predecessor to retrieve."""
    episodes = toy_episodes(["expert", "expert"], length=20)
    for hand in ([0.3, 0.3], [0.9, 0.1]):
        n = 10
        episodes.append(
            {
                "observation.state": np.tile([*hand, 0.0], (n, 1)),
                "observation.environment_state": np.tile([0.4, 0.4, 0.75, 0.75], (n, 1)),
                "action": np.zeros((n, 3)),
                "next.success": np.zeros((n, 1), dtype=bool),
            }
        )
    root = tmp_path_factory.mktemp("constant") / "src"
    write_dataset(root, "lerobot_sbr/constant", toy_features(0), [(TASK, ep) for ep in episodes])
    return Toy("lerobot_sbr/constant", root, tree_hashes(root))


def test_delta_that_retrieves_nothing(cli, fast_args, constant_imperfect, tmp_path):
    source = constant_imperfect
    out = tmp_path / "out"
    dry = retrieve(
        cli, fast_args, source, out, "--expert-episodes", "0-1", "--dry-run", "--delta", "0.5", "0.95"
    )
    assert dry.rc == 0, dry.err
    assert leftovers(out) == []
    result = retrieve(cli, fast_args, source, out, "--expert-episodes", "0-1", "--delta", "0.95")
    assert_fails(result, "δ=0.95 retrieves nothing", "--delta", "--dry-run")
    assert_nothing_written(out, source)


# ------------------------------------------------------------------------------------------------------
# Bugs (xfail until lerobot_sbr is fixed)
# ------------------------------------------------------------------------------------------------------


def test_output_root_above_the_source_is_refused(cli, fast_args, toy_plain, tmp_path):
    parent = tmp_path / "parent"
    parent.mkdir()
    source = Toy(toy_plain.repo_id, parent / "toy", {})
    shutil.copytree(toy_plain.root, source.root)
    source.hashes = tree_hashes(source.root)
    result = retrieve(cli, fast_args, source, parent, *EXPERTS, "--delta", "0.9", "--force")
    assert source.root.exists(), "the source dataset was deleted"
    assert_fails(result, "--output-root")
    assert tree_hashes(source.root) == source.hashes


def test_output_root_inside_the_source_is_refused(cli, fast_args, toy_plain, copy_dataset):
    source = copy_dataset(toy_plain)
    out = source.root / "sbr"
    result = retrieve(cli, fast_args, source, out, *EXPERTS, "--delta", "0.9")
    assert_fails(result, "--output-root")
    assert tree_hashes(source.root) == source.hashes


def test_output_root_equal_to_the_expert_root_is_refused(
    cli, fast_args, toy_plain, experts_plain, copy_dataset
):
    experts = copy_dataset(experts_plain)
    result = retrieve(
        cli,
        fast_args,
        toy_plain,
        experts.root,
        "--expert-repo-id",
        experts.repo_id,
        "--expert-root",
        experts.root,
        "--force",
    )
    assert tree_hashes(experts.root) == experts.hashes, "the expert dataset was replaced"
    assert_fails(result, "--output-root")


def test_missing_expert_root_names_the_flag(cli, fast_args, toy_plain, tmp_path):
    result = retrieve(
        cli,
        fast_args,
        toy_plain,
        tmp_path / "out",
        "--expert-repo-id",
        "x/experts",
        "--expert-root",
        tmp_path / "nope",
    )
    assert_fails(result, "does not exist", "--expert.root")


def test_root_dot_writes_next_to_the_dataset(cli, fast_args, copy_dataset, toy_plain, monkeypatch):
    source = copy_dataset(toy_plain)
    monkeypatch.chdir(source.root)
    result = cli(
        ["retrieve", "--repo-id", source.repo_id, "--root", ".", *EXPERTS, "--delta", "0.9", *fast_args]
    )
    assert result.rc == 0, result.err
    assert (source.root.with_name(source.root.name + "_sbr") / "sbr_report.json").exists()
    assert tree_hashes(source.root) == source.hashes


def test_the_demo_config_points_at_the_generated_dataset():
    # `make demo` runs from the repo root; the config's paths are relative to its own folder.
    from pathlib import Path

    from lerobot_sbr.retrieve.config_file import read_config_file

    repo = Path(__file__).resolve().parents[2]
    values = read_config_file(repo / "configs" / "retrieve" / "toy_reach.json")
    assert Path(values["dataset"]["root"]).resolve() == (repo / "data" / "generated" / "toy_reach").resolve()
    output = (repo / "data" / "generated" / "toy_reach_sbr").resolve()
    assert Path(values["output"]["root"]).resolve() == output
