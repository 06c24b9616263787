"""End-to-end tests of `lerobot-sbr retrieve` on real LeRobotDataset files (method.md, "Output")."""

from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import pytest
import torch
from conftest import (
    EXPERT_TASK,
    FAST_ARGS,
    MAIN_CONTEXT_AFTER,
    MAIN_CONTEXT_BEFORE,
    MAIN_DELTA,
    MAIN_GAMMA,
    TOY_REPO_ID,
    VENV_BIN,
    leftovers,
    tree_hashes,
    tree_listing,
)

from lerobot_sbr.sim.toy_reach import LABELS_FILE, TASK

SBR_KEYS = ("sbr.weight", "sbr.step", "sbr.source_episode", "sbr.source_frame", "sbr.source_dataset")
PLAIN_KEYS = ("observation.state", "observation.environment_state", "action", "next.success")
CAMERA = "observation.images.top"


def load(repo_id, root):
    from lerobot.datasets import LeRobotDataset

    return LeRobotDataset(repo_id, root=root)


def columns(dataset, keys) -> dict[str, np.ndarray]:
    """Per-frame columns of a loaded dataset as (N, d) arrays, in row order."""
    hf = dataset.hf_dataset.with_format("numpy", columns=list(keys))
    n = len(hf)
    return {k: np.asarray(hf[:][k]).reshape(n, -1) for k in keys}


def episode_starts(dataset) -> dict[int, int]:
    return {int(ep["episode_index"]): int(ep["dataset_from_index"]) for ep in dataset.meta.episodes}


def task_of_rows(dataset) -> list[str]:
    names = {
        int(i): str(t)
        for t, i in zip(dataset.meta.tasks.index, dataset.meta.tasks["task_index"], strict=True)
    }
    return [names[int(i)] for i in columns(dataset, ["task_index"])["task_index"][:, 0]]


@pytest.fixture(scope="module")
def main_out(main_run):
    return load(main_run.output_repo_id, main_run.output_root)


@pytest.fixture(scope="module")
def main_src(main_run):
    return load(main_run.source.repo_id, main_run.source.root)


@pytest.fixture(scope="module")
def main_cols(main_out):
    keys = [*PLAIN_KEYS, *SBR_KEYS, "episode_index", "frame_index"]
    return columns(main_out, keys)


# ------------------------------------------------------------------------------------------------------
# The main run: --expert-episodes 0-2 on the video dataset, default output folder
# ------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_output_is_a_v3_dataset_at_the_default_location(main_run, main_out):
    assert main_run.output_root == main_run.source.root.with_name(main_run.source.root.name + "_sbr")
    assert main_run.output_repo_id == f"{TOY_REPO_ID}_sbr"
    info = json.loads((main_run.output_root / "meta" / "info.json").read_text())
    assert info["codebase_version"].startswith("v3")
    assert main_out.meta.total_episodes == main_run.report["output"]["num_episodes"]
    assert main_out.num_frames == main_run.report["output"]["num_frames"] == len(main_out)
    assert str(main_run.output_root) in main_run.result.out  # the summary says where it wrote
    assert main_out.fps == 10


@pytest.mark.slow
def test_output_has_every_source_feature_and_the_sbr_columns(main_out, main_src):
    src_features = {k: v for k, v in main_src.meta.features.items()}
    out_features = main_out.meta.features
    for key, ft in src_features.items():
        assert key in out_features, key
        assert out_features[key]["dtype"] == ft["dtype"], key
        assert tuple(out_features[key]["shape"]) == tuple(ft["shape"]), key
        assert out_features[key].get("names") == ft.get("names"), key
    assert out_features[CAMERA]["dtype"] == "video"
    assert CAMERA in main_out.meta.video_keys
    assert out_features["sbr.weight"]["dtype"] == "float32"
    for key in SBR_KEYS[1:]:
        assert out_features[key]["dtype"] == "int64"
    assert set(out_features) == set(src_features) | set(SBR_KEYS)


@pytest.mark.slow
def test_expert_episodes_are_written_whole_with_weight_one(main_run, main_cols):
    report = main_run.report
    assert report["expert_episodes"] == [0, 1, 2]
    ep = main_cols["episode_index"][:, 0]
    for entry in report["expert_output_episodes"]:
        rows, src_ep = ep == entry["output_episode"], entry["source_episode"]
        assert rows.sum() == 30
        assert (main_cols["sbr.source_episode"][rows, 0] == src_ep).all()
        np.testing.assert_array_equal(main_cols["sbr.source_frame"][rows, 0], np.arange(30))
        assert (main_cols["sbr.step"][rows, 0] == -1).all()
        assert (main_cols["sbr.weight"][rows, 0] == 1.0).all()
    # Only expert frames have step -1 and weight 1.
    assert (main_cols["sbr.step"][:, 0] == -1).sum() == 90
    assert [e["source_episode"] for e in report["expert_output_episodes"]] == [0, 1, 2]


@pytest.mark.slow
def test_retrieved_episodes_follow_the_report_segments(main_run, main_cols):
    report = main_run.report
    segments = report["segments"]
    assert segments, "the fixture's δ must retrieve something"
    ep = main_cols["episode_index"][:, 0]
    assert sorted(set(ep.tolist())) == list(range(3 + len(segments)))
    experts = [e["output_episode"] for e in report["expert_output_episodes"]]
    assert sorted([s["output_episode"] for s in segments] + experts) == list(range(3 + len(segments)))
    for seg in segments:
        rows = ep == seg["output_episode"]
        assert seg["source_episode"] in report["imperfect_episodes"]
        assert (main_cols["sbr.source_episode"][rows, 0] == seg["source_episode"]).all()
        frames = main_cols["sbr.source_frame"][rows, 0]
        np.testing.assert_array_equal(frames, np.arange(seg["start"], seg["end"] + 1))
        np.testing.assert_array_equal(main_cols["frame_index"][rows, 0], np.arange(len(frames)))
        step = main_cols["sbr.step"][rows, 0]
        retrieved = step >= 0
        assert retrieved.sum() == seg["num_retrieved"] > 0
        assert sorted(set(step[retrieved].tolist())) == seg["steps"]
        assert frames[retrieved][0] == seg["first_retrieved"]
        assert frames[retrieved][-1] == seg["last_retrieved"]
        # Context padding: as many frames as asked, clipped to the 30-frame episode; all other frames are
        # context (step -2).
        assert seg["start"] == max(0, seg["first_retrieved"] - MAIN_CONTEXT_BEFORE)
        assert seg["end"] == min(29, seg["last_retrieved"] + MAIN_CONTEXT_AFTER)
        assert set(step[~retrieved].tolist()) <= {-2}
    # Segments are ordered by source episode and start frame and never overlap.
    keys = [(s["source_episode"], s["start"], s["end"]) for s in segments]
    assert keys == sorted(keys)
    for a, b in zip(keys, keys[1:], strict=False):
        assert a[0] != b[0] or a[2] < b[1]


@pytest.mark.slow
def test_weights_are_gamma_to_the_step_and_zero_for_context(main_cols):
    step = main_cols["sbr.step"][:, 0]
    weight = main_cols["sbr.weight"][:, 0]
    assert set(np.unique(step).tolist()) <= {-2, -1} | set(range(100))
    retrieved = step >= 0
    assert retrieved.any() and (step == -2).any()
    np.testing.assert_allclose(weight[retrieved], MAIN_GAMMA ** step[retrieved].astype(float), rtol=1e-6)
    assert (weight[step == -2] == 0).all()
    assert (weight[step == -1] == 1).all()
    assert len(set(step[retrieved].tolist())) > 1  # several steps, so γ^k is checked for k > 0


@pytest.mark.slow
def test_every_output_frame_equals_its_source_frame(main_out, main_src, main_cols):
    src_cols = columns(main_src, PLAIN_KEYS)
    starts = episode_starts(main_src)
    src_rows = np.array(
        [
            starts[int(e)] + int(f)
            for e, f in zip(
                main_cols["sbr.source_episode"][:, 0], main_cols["sbr.source_frame"][:, 0], strict=True
            )
        ]
    )
    for key in PLAIN_KEYS:
        np.testing.assert_array_equal(main_cols[key], src_cols[key][src_rows], err_msg=key)
    src_tasks = task_of_rows(main_src)
    assert task_of_rows(main_out) == [src_tasks[r] for r in src_rows]


@pytest.mark.slow
def test_steps_match_the_search_arrays(main_run, main_src, main_cols):
    """The saved per-frame search result (sbr_frames.npz) says the same as the written columns."""
    arrays = np.load(main_run.output_root / "sbr_frames.npz")
    starts = episode_starts(main_src)
    position = {int(r): i for i, r in enumerate(arrays["imperfect_rows"])}
    step = main_cols["sbr.step"][:, 0]
    for e, f, s in zip(
        main_cols["sbr.source_episode"][:, 0], main_cols["sbr.source_frame"][:, 0], step, strict=True
    ):
        if s == -1:
            continue
        searched = arrays["step"][position[starts[int(e)] + int(f)]]
        assert (searched == s) if s >= 0 else (searched == -1)
    # Every retrieved frame was written, exactly once.
    assert (arrays["step"] >= 0).sum() == (step >= 0).sum()


def assert_video_matches_source(out, src, out_episode: int) -> int:
    """The decoded frames of one output episode are close to the decoded source frames they name, and that
    alignment beats every other (shifted by 1-3 frames, reversed): the lossy codec (encoded twice) blurs
    single frames, but not a whole episode. Returns how many other alignments could be told apart."""
    out_rows = np.flatnonzero(columns(out, ["episode_index"])["episode_index"][:, 0] == out_episode)
    items = [out[int(i)] for i in out_rows]
    episode = int(items[0]["sbr.source_episode"])
    frames = np.array([int(item["sbr.source_frame"]) for item in items])
    start = episode_starts(src)[episode]
    length = int(src.meta.episodes[episode]["length"])
    source = torch.stack([src[start + j][CAMERA] for j in range(length)])
    images = torch.stack([item[CAMERA] for item in items])
    assert tuple(images.shape[1:]) == (3, 32, 32) and images.dtype == torch.float32
    diff = (images[:, None] - source[None]).abs().mean(dim=(2, 3, 4)).numpy()  # (output frame, source frame)
    source_diff = (source[:, None] - source[None]).abs().mean(dim=(2, 3, 4)).numpy()
    rows = np.arange(len(frames))
    claimed = diff[rows, frames]
    assert claimed.max() < 0.04 and claimed.mean() < 0.02, claimed
    alternatives = {f"shift {s}": frames + s for s in (-3, -2, -1, 1, 2, 3)}
    alternatives["reversed"] = frames[::-1]
    checked = 0
    for name, other in alternatives.items():
        # Only where the alternative names a visibly different source frame (the arm may stand still).
        mask = (other >= 0) & (other < length)
        mask[mask] &= source_diff[frames[mask], other[mask]] > 0.01
        if mask.sum() < 3:
            continue
        checked += 1
        wrong = diff[rows[mask], other[mask]].mean()
        assert claimed[mask].mean() < wrong, (name, claimed[mask].mean(), wrong)
    return checked


@pytest.mark.slow
def test_decoded_video_frames_are_close_to_the_source(main_run, main_out, main_src):
    segments = main_run.report["segments"]
    longest = max(segments, key=lambda seg: seg["end"] - seg["start"])
    assert assert_video_matches_source(main_out, main_src, 0) == 7  # expert episode 0: the arm moves
    assert_video_matches_source(main_out, main_src, longest["output_episode"])


@pytest.mark.slow
def test_report_and_card_are_in_the_output(main_run, main_cols):
    root = main_run.output_root
    report = json.loads((root / "sbr_report.json").read_text())
    search = report["search"][str(MAIN_DELTA)]
    step = main_cols["sbr.step"][:, 0]
    per_step = search["retrieved_per_step"]
    assert sum(per_step) == search["num_retrieved"] == (step >= 0).sum() > 0
    for k, count in enumerate(per_step):
        assert count == (step == k).sum(), k
    assert (step >= len(per_step)).sum() == 0
    p = report["parameters"]
    assert (p["delta"], p["gamma"], p["k"]) == (MAIN_DELTA, MAIN_GAMMA, 10)
    assert (p["context_before"], p["context_after"]) == (MAIN_CONTEXT_BEFORE, MAIN_CONTEXT_AFTER)
    assert p["world_model"]["steps"] == 40 and p["world_model"]["hidden_dim"] == 32
    assert report["source"]["repo_id"] == TOY_REPO_ID
    assert report["source"]["num_episodes"] == 10 and report["source"]["num_frames"] == 300
    assert report["num_expert_frames"] == 90 and report["num_imperfect_frames"] == 210
    assert report["image_features"]["kind"] == "scratch"
    assert report["image_features"]["cameras"] == [CAMERA]
    retrieved_per_source = {int(e): v["retrieved"] for e, v in report["per_source_episode"].items()}
    src_ep = main_cols["sbr.source_episode"][:, 0]
    for e, count in retrieved_per_source.items():
        assert count == ((src_ep == e) & (step >= 0)).sum(), e
    card = (root / "README.md").read_text()
    assert card.startswith("---")  # a hub dataset card with YAML metadata
    assert "lerobot-sbr" in card and "SBR" in card
    for text in (f"δ={MAIN_DELTA}", "K=10", f"γ={MAIN_GAMMA}", TOY_REPO_ID, "sbr.weight", "sbr_report.json"):
        assert text in card, text


@pytest.mark.slow
def test_dry_run_prints_one_row_per_delta(toy_video, main_run, camera_args):
    """Through the console script: one row per δ, nothing written; δ=0.9 agrees with the real run."""
    parent = toy_video.root.parent
    before = tree_listing(parent)
    out = parent / "dry_out"
    proc = subprocess.run(
        [
            str(VENV_BIN / "lerobot-sbr"),
            "retrieve",
            *toy_video.args(),
            "--expert-episodes",
            "0-2",
            "--dry-run",
            "--delta",
            "0.9",
            "0.95",
            "0.99",
            "--output-root",
            str(out),
            *FAST_ARGS,
            *camera_args,
        ],
        capture_output=True,
        text=True,
        env={**os.environ, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"},
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    rows = {}
    for line in proc.stdout.splitlines():
        parts = line.split(maxsplit=5)  # delta, radius, expert-like, total, weight share, per step
        try:
            share = float(parts[4].removesuffix("%"))
            rows[float(parts[0])] = [int(parts[2]), int(parts[3]), json.loads(parts[5]), share]
        except (ValueError, IndexError):
            continue
    assert sorted(rows) == [0.9, 0.95, 0.99]
    for _expert_like, total, per_step, share in rows.values():
        assert total == sum(per_step) and 0 <= share <= 100 and (share > 0) == (total > 0)
    assert rows[0.9][1] > 0
    assert rows[0.9][2] == main_run.report["search"][str(MAIN_DELTA)]["retrieved_per_step"]
    assert "Wrote" not in proc.stdout
    assert tree_listing(parent) == before  # no output, no staging folder, nothing else
    assert leftovers(out) == []


@pytest.mark.slow
def test_source_files_are_never_modified(toy_video, main_run, expert_repo_run):
    assert tree_hashes(toy_video.root) == toy_video.hashes
    assert tree_hashes(expert_repo_run.expert_source.root) == expert_repo_run.expert_source.hashes


# ------------------------------------------------------------------------------------------------------
# The other expert-selection rules
# ------------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_expert_repo_id_takes_the_experts_from_a_second_dataset(expert_repo_run):
    run = expert_repo_run
    report = run.report
    assert report["expert_source"]["repo_id"] == run.expert_source.repo_id
    assert report["expert_episodes"] == [0, 1, 2]
    assert report["imperfect_episodes"] == list(range(10))  # every episode of the main dataset
    assert [e["source"] for e in report["expert_output_episodes"]] == ["expert"] * 3
    out = load(run.output_repo_id, run.output_root)
    main_src = load(run.source.repo_id, run.source.root)
    expert_src = load(run.expert_source.repo_id, run.expert_source.root)
    cols = columns(out, [*PLAIN_KEYS, *SBR_KEYS, "episode_index"])
    step = cols["sbr.step"][:, 0]
    is_expert = step == -1
    assert is_expert.sum() == 90
    experts = {e["output_episode"] for e in report["expert_output_episodes"]}
    assert set(np.unique(cols["episode_index"][is_expert, 0]).tolist()) == experts
    assert not experts & set(np.unique(cols["episode_index"][~is_expert, 0]).tolist())
    assert (step[~is_expert] >= 0).any()
    for src, mask in ((expert_src, is_expert), (main_src, ~is_expert)):
        starts = episode_starts(src)
        src_cols = columns(src, PLAIN_KEYS)
        rows = [
            starts[int(e)] + int(f)
            for e, f in zip(
                cols["sbr.source_episode"][mask, 0], cols["sbr.source_frame"][mask, 0], strict=True
            )
        ]
        for key in PLAIN_KEYS:
            np.testing.assert_array_equal(cols[key][mask], src_cols[key][rows], err_msg=key)
    # The experts' video frames come from the expert dataset's videos, the others from the main one's.
    assert (
        assert_video_matches_source(out, expert_src, report["expert_output_episodes"][1]["output_episode"])
        == 7
    )
    longest = max(report["segments"], key=lambda seg: seg["end"] - seg["start"])
    assert_video_matches_source(out, main_src, longest["output_episode"])


def test_expert_task_selects_the_episodes_of_that_task(cli, fast_args, task_split, tmp_path):
    out = tmp_path / "out"
    result = cli(
        ["retrieve", *task_split.args(), "--expert-task", EXPERT_TASK, "--delta", "0.9", "--output-root", out]
        + fast_args
    )
    assert result.rc == 0, result.err
    report = json.loads((out / "sbr_report.json").read_text())
    assert report["expert_episodes"] == [0, 1, 2]
    assert report["imperfect_episodes"] == [3, 4, 5, 6, 7]
    ds = load(f"{task_split.repo_id}_sbr", out)
    cols = columns(ds, ["sbr.step", "sbr.source_episode"])
    tasks = task_of_rows(ds)
    is_expert = cols["sbr.step"][:, 0] == -1
    assert is_expert.sum() == 90 and (~is_expert).any()
    assert {tasks[i] for i in np.flatnonzero(is_expert)} == {EXPERT_TASK}
    assert {tasks[i] for i in np.flatnonzero(~is_expert)} == {TASK}
    assert set(cols["sbr.source_episode"][~is_expert, 0].tolist()) <= {3, 4, 5, 6, 7}
    assert tree_hashes(task_split.root) == task_split.hashes


def test_expert_success_key_selects_the_successful_episodes(cli, fast_args, toy_plain, tmp_path):
    labels = json.loads((toy_plain.root / LABELS_FILE).read_text())["episodes"]
    successful = [e["episode_index"] for e in labels if e["success"]]
    assert 3 <= len(successful) < 10  # the experts and some recoveries
    out = tmp_path / "out"
    result = cli(
        [
            "retrieve",
            *toy_plain.args(),
            "--expert-success-key",
            "next.success",
            "--delta",
            "0.9",
            "--output-root",
            out,
        ]
        + fast_args
    )
    assert result.rc == 0, result.err
    report = json.loads((out / "sbr_report.json").read_text())
    assert report["expert_episodes"] == successful
    assert report["imperfect_episodes"] == [e for e in range(10) if e not in successful]
    ds = load(f"{TOY_REPO_ID}_sbr", out)
    cols = columns(ds, ["sbr.step", "sbr.source_episode", "episode_index", "next.success"])
    expert = cols["sbr.step"][:, 0] == -1
    assert sorted(set(cols["sbr.source_episode"][expert, 0].tolist())) == successful
    # Every expert output episode ends in success; retrieved frames come from the other episodes.
    for entry in report["expert_output_episodes"]:
        rows = np.flatnonzero(cols["episode_index"][:, 0] == entry["output_episode"])
        assert bool(cols["next.success"][rows[-1], 0])
    assert not set(cols["sbr.source_episode"][~expert, 0].tolist()) & set(successful)
    assert tree_hashes(toy_plain.root) == toy_plain.hashes


# ------------------------------------------------------------------------------------------------------
# --force
# ------------------------------------------------------------------------------------------------------


def test_force_replaces_an_existing_output_and_no_force_leaves_it(cli, fast_args, toy_plain, tmp_path):
    out = tmp_path / "out"
    base = ["retrieve", *toy_plain.args(), "--expert-episodes", "0-2", "--output-root", out, *fast_args]
    first = cli([*base, "--delta", "0.9"])
    assert first.rc == 0, first.err
    written = tree_hashes(out)

    again = cli([*base, "--delta", "0.95"])
    assert again.rc == 2
    assert "already exists" in again.err and "--force" in again.err
    assert tree_hashes(out) == written
    assert leftovers(out) == [out]

    forced = cli([*base, "--delta", "0.95", "--gamma", "0.5", "--force"])
    assert forced.rc == 0, forced.err
    report = json.loads((out / "sbr_report.json").read_text())
    assert report["parameters"]["delta"] == 0.95 and report["parameters"]["gamma"] == 0.5
    assert tree_hashes(out) != written
    assert leftovers(out) == [out]  # no staging or old folder left beside it
    ds = load(f"{TOY_REPO_ID}_sbr", out)
    assert ds.num_frames == report["output"]["num_frames"]
    weight = columns(ds, ["sbr.weight", "sbr.step"])
    retrieved = weight["sbr.step"][:, 0] >= 0
    np.testing.assert_allclose(
        weight["sbr.weight"][retrieved, 0], 0.5 ** weight["sbr.step"][retrieved, 0].astype(float), rtol=1e-6
    )
    assert tree_hashes(toy_plain.root) == toy_plain.hashes


def test_force_replaces_a_folder_that_is_not_a_dataset(cli, fast_args, toy_plain, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "stale.txt").write_text("old")
    result = cli(
        ["retrieve", *toy_plain.args(), "--expert-episodes", "0-2", "--delta", "0.9", "--output-root", out]
        + ["--force", *fast_args]
    )
    assert result.rc == 0, result.err
    assert not (out / "stale.txt").exists()
    assert (out / "sbr_report.json").exists() and (out / "meta" / "info.json").exists()
    assert leftovers(out) == [out]


# ------------------------------------------------------------------------------------------------------
# --for-unweighted-policy
# ------------------------------------------------------------------------------------------------------


def test_unweighted_flavour_writes_only_retrieved_frames(cli, fast_args, toy_plain, tmp_path):
    args = ["retrieve", *toy_plain.args(), "--expert-episodes", "0-2", "--delta", "0.9", *fast_args]
    weighted = cli([*args, "--output-root", tmp_path / "weighted"])
    unweighted = cli([*args, "--output-root", tmp_path / "unweighted", "--for-unweighted-policy"])
    assert weighted.rc == 0 and unweighted.rc == 0, weighted.err + unweighted.err
    assert "--policy.type=baku_sbr" in weighted.out and "act_sbr, diffusion_sbr, baku_sbr" in weighted.out
    assert "--policy.type=act " in unweighted.out and "unweighted flavour" in unweighted.out
    cols = {}
    for name in ("weighted", "unweighted"):
        ds = load(f"{TOY_REPO_ID}_sbr", tmp_path / name)
        cols[name] = columns(ds, ["sbr.weight", "sbr.step", "sbr.source_episode", "sbr.source_frame"])
    w = cols["weighted"]["sbr.weight"][:, 0]
    assert (w == 0).any(), "the weighted output has context frames, so the comparison means something"
    assert (cols["unweighted"]["sbr.weight"][:, 0] > 0).all()

    # The same retrieved frames, with the same steps: only the weight-0 frames are left out.
    def retrieved(c):
        keep = c["sbr.step"][:, 0] >= 0
        keys = ("sbr.source_episode", "sbr.source_frame", "sbr.step")
        return sorted(zip(*(c[k][keep, 0].tolist() for k in keys), strict=True))

    assert retrieved(cols["unweighted"]) == retrieved(cols["weighted"])
    report = json.loads((tmp_path / "unweighted" / "sbr_report.json").read_text())
    assert report["output"]["flavour"] == "unweighted" and report["output"]["context_frames"] == 0
    assert "unweighted_cost" in report["output"]
    assert report["output"]["repo_id"] == f"{TOY_REPO_ID}_sbr_unweighted"  # not the weighted output's id
    card = (tmp_path / "unweighted" / "README.md").read_text()
    assert "No context frames" in card and "--policy.type=act " in card and "Context padding" not in card
    weighted_card = (tmp_path / "weighted" / "README.md").read_text()
    assert "--policy.type=baku_sbr" in weighted_card and "--dataset.root=" in weighted_card
    assert "`--output.policy=TYPE`" in weighted_card  # how to fit the context to act_sbr or diffusion_sbr
    for seg in report["segments"]:
        assert seg["start"] == seg["first_retrieved"] and seg["end"] == seg["last_retrieved"]
        assert seg["num_retrieved"] == seg["end"] - seg["start"] + 1
