"""``output.policy`` (issue 29, item 4): the context frames around each segment follow the observation
history and action chunk of the policy to be trained, read from its config; explicit context keys still
win; the summary's Next: command and the card name that policy."""

from __future__ import annotations

import json

import pytest
from conftest import FAST_ARGS

from lerobot_sbr.retrieve.command import config_from_args
from lerobot_sbr.retrieve.policy_context import context_from_indices, policy_context

BASE = ["--repo-id", "me/data", "--expert-episodes", "0-2"]


def test_context_covers_the_delta_indices():
    assert context_from_indices(None, list(range(10))) == (0, 9)
    assert context_from_indices([-1, 0], list(range(-1, 15))) == (1, 14)
    assert context_from_indices([-3, -2, -1, 0], None) == (3, 0)


def test_each_policy_context_is_its_configs_own():
    from lerobot_sbr.policies.act_sbr.configuration_act_sbr import ActSbrConfig
    from lerobot_sbr.policies.baku_sbr.configuration_baku_sbr import BakuSbrConfig
    from lerobot_sbr.policies.diffusion_sbr.configuration_diffusion_sbr import DiffusionSbrConfig

    act, baku = ActSbrConfig(device="cpu"), BakuSbrConfig(device="cpu")
    diffusion = DiffusionSbrConfig(device="cpu")
    assert policy_context("act_sbr") == (0, act.chunk_size - 1) == (0, 99)
    assert policy_context("baku_sbr") == (baku.n_obs_steps - 1, baku.chunk_size - 1) == (0, 9)
    before, after = diffusion.n_obs_steps - 1, diffusion.horizon - diffusion.n_obs_steps
    assert policy_context("diffusion_sbr") == (before, after)


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        ([], ("baku_sbr", 0, 9)),  # the old default context, unchanged
        (["--output.policy=act_sbr"], ("act_sbr", 0, 99)),
        (["--output.policy=diffusion_sbr"], ("diffusion_sbr", *policy_context("diffusion_sbr"))),
        (["--output.policy=act_sbr", "--output.context_after=20"], ("act_sbr", 0, 20)),
        (["--output.policy=diffusion_sbr", "--context-before", "4"], ("diffusion_sbr", 4, 62)),
    ],
)
def test_the_policy_sets_the_context_and_explicit_keys_win(flags, expected):
    output = config_from_args([*BASE, *flags]).output
    assert (output.policy, output.context_before, output.context_after) == expected


def test_an_unknown_policy_is_one_line_and_exit_2(cli):
    result = cli(["retrieve", *BASE, "--output.policy=pi0"])
    assert result.rc == 2 and "Traceback" not in result.err
    assert len(result.err.strip().splitlines()) == 1 and "output.policy" in result.err, result.err
    assert "baku_sbr, act_sbr, diffusion_sbr" in result.err


def test_an_act_sbr_output_has_act_sized_context_and_says_so(cli, toy_plain, tmp_path):
    out = tmp_path / "out"
    args = ["retrieve", *toy_plain.args(), "--expert-episodes", "0-2", "--delta", "0.9", *FAST_ARGS]
    result = cli([*args, "--output-root", out, "--output.policy=act_sbr"])
    assert result.rc == 0, result.err
    report = json.loads((out / "sbr_report.json").read_text())
    p = report["parameters"]
    assert (p["policy"], p["context_before"], p["context_after"]) == ("act_sbr", 0, 99)
    assert p["policy_defaults"] == {"context_before": 0, "context_after": 99, "shape": "action chunk 100"}
    # toy_plain's episodes have 30 frames: 99 frames of context reach the end of each source episode.
    for segment in report["segments"]:
        assert segment["end"] == 29, segment
    assert "--policy.type=act_sbr" in result.out
    card = (out / "README.md").read_text()
    assert "--policy.type=act_sbr" in card and "sized for `act_sbr` (action chunk 100" in card
