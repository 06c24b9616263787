"""`retrieve --min-expert-frame-share`: each expert episode written until the experts make that share."""

import json

import numpy as np
import pandas as pd
import pytest
from conftest import output_frames

from lerobot_sbr.constants import REPORT_NAME, STEP_KEY, WEIGHT_KEY

ARGS = ["--expert-episodes", "0-2", "--delta", "0.9", "--gamma", "0.8"]
SOURCE_EPISODE = "sbr.source_episode"
SOURCE_FRAME = "sbr.source_frame"


def _retrieve(cli, toy, fast_args, out, *extra):
    result = cli(["retrieve", *toy.args(), *ARGS, *fast_args, "--output-root", out, *extra])
    assert result.rc == 0, result.err
    return result, output_frames(out), json.loads((out / REPORT_NAME).read_text())


def _retrieved_rows(frames):
    rows = frames[frames[STEP_KEY] != -1]
    return rows.sort_values([SOURCE_EPISODE, SOURCE_FRAME, "episode_index"])[
        [SOURCE_EPISODE, SOURCE_FRAME, WEIGHT_KEY]
    ]


def test_experts_are_repeated_until_they_make_the_share(cli, fast_args, toy_plain, tmp_path):
    _, plain, plain_report = _retrieve(cli, toy_plain, fast_args, tmp_path / "plain")
    result, copied, report = _retrieve(
        cli, toy_plain, fast_args, tmp_path / "copied", "--min-expert-frame-share", "0.8"
    )
    expert_frames = int((plain[STEP_KEY] == -1).sum())
    other = len(plain) - expert_frames
    k = report["output"]["expert_copies"]
    assert plain_report["output"]["expert_copies"] == 1 and k > 1  # the toy retrieves enough to need copies
    assert (
        k * expert_frames / (k * expert_frames + other)
        >= 0.8
        > (k - 1) * expert_frames / ((k - 1) * expert_frames + other)
    )
    assert int((copied[STEP_KEY] == -1).sum()) == k * expert_frames and len(copied) == len(plain) + (
        k - 1
    ) * (expert_frames)
    # the retrieved and context frames and their weights are the same
    pd.testing.assert_frame_equal(
        _retrieved_rows(plain).reset_index(drop=True), _retrieved_rows(copied).reset_index(drop=True)
    )
    entries = report["expert_output_episodes"]
    assert sorted((e["source_episode"], e["copy"]) for e in entries) == [
        (ep, c) for ep in range(3) for c in range(k)
    ]
    for e in entries:  # each copy holds its expert episode whole, at weight 1
        rows = copied[copied["episode_index"] == e["output_episode"]]
        assert (rows[SOURCE_EPISODE] == e["source_episode"]).all() and len(rows) == e["length"]
        np.testing.assert_allclose(rows[WEIGHT_KEY].to_numpy(), 1.0)
    retrieved_weight = copied[WEIGHT_KEY].to_numpy(np.float64)[copied[STEP_KEY].to_numpy() >= 0].sum()
    share = retrieved_weight / (retrieved_weight + k * expert_frames)
    np.testing.assert_allclose(report["output"]["retrieved_weight_share"], share, atol=1e-3)
    assert f"Each expert episode is written {k} times" in result.out
    card = (tmp_path / "copied" / "README.md").read_text()
    assert f"written {k} times each (`--min-expert-frame-share 0.8`)" in card
    assert report["parameters"]["min_expert_frame_share"] == 0.8


def test_the_share_cap_counts_every_copy(cli, fast_args, toy_plain, tmp_path):
    _, frames, report = _retrieve(
        cli,
        toy_plain,
        fast_args,
        tmp_path / "out",
        "--min-expert-frame-share",
        "0.8",
        "--max-retrieved-share",
        "0.05",
    )
    step, weight = frames[STEP_KEY].to_numpy(), frames[WEIGHT_KEY].to_numpy(np.float64)
    share = weight[step >= 0].sum() / weight[step >= -1].sum()
    assert report["output"]["expert_copies"] > 1
    np.testing.assert_allclose(share, 0.05, rtol=1e-3)


def test_the_output_loads_as_a_lerobot_dataset(cli, fast_args, toy_plain, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = tmp_path / "out"
    _, frames, report = _retrieve(cli, toy_plain, fast_args, out, "--min-expert-frame-share", "0.8")
    ds = LeRobotDataset(report["output"]["repo_id"], root=out)
    assert ds.num_episodes == report["output"]["num_episodes"] and ds.num_frames == len(frames)


@pytest.mark.parametrize("value", ["1", "-0.2", "1.5"])
def test_bad_shares_are_refused(cli, fast_args, toy_plain, tmp_path, value):
    out = tmp_path / "out"
    result = cli(
        [
            "retrieve",
            *toy_plain.args(),
            *ARGS,
            *fast_args,
            "--output-root",
            out,
            "--min-expert-frame-share",
            value,
        ]
    )
    assert result.rc == 2 and "--min-expert-frame-share" in result.err and "[0, 1)" in result.err, result.err
    assert "Traceback" not in result.err and not out.exists()
