"""`retrieve --delta auto`: δ chosen from the data, shown by --dry-run and recorded in the report."""

import json

import pytest

from lerobot_sbr.constants import REPORT_NAME
from lerobot_sbr.engine.delta_selection import DEFAULT_CANDIDATES
from lerobot_sbr.retrieve.config import read_config_file

EXPERTS = ["--expert-episodes", "0-2"]


def _retrieve(cli, fast_args, toy, out, *args):
    return cli(["retrieve", *toy.args(), *EXPERTS, *fast_args, "--output-root", out, *args])


@pytest.mark.parametrize("criterion", ["holdout", "expert_spread"])
def test_auto_delta_is_chosen_and_reported(cli, fast_args, toy_plain, tmp_path, criterion):
    out = tmp_path / "out"
    result = _retrieve(cli, fast_args, toy_plain, out, "--delta", "auto", "--delta-criterion", criterion)
    assert result.rc == 0, result.err
    report = json.loads((out / REPORT_NAME).read_text())
    selection = report["delta_selection"]
    assert selection["criterion"] == criterion
    assert [float(d) for d in selection["scores"]] == list(DEFAULT_CANDIDATES)
    chosen = selection["delta"]
    assert 0 <= chosen < 1 and report["parameters"]["delta"] == chosen
    assert list(report["search"]) == [str(chosen)]
    assert f"chose δ={chosen:g}" in result.out
    if criterion == "holdout":  # the lowest held-out error, ties to the larger δ
        best = min(selection["scores"].values())
        assert selection["scores"][str(chosen)] == best


def test_dry_run_compares_auto_with_fixed_deltas(cli, fast_args, toy_plain, tmp_path):
    result = _retrieve(cli, fast_args, toy_plain, tmp_path / "o", "--delta", "auto", "0.9", "--dry-run")
    assert result.rc == 0, result.err
    assert "--delta auto (holdout, held-out action MSE per candidate: 0.8: " in result.out
    assert not (tmp_path / "o").exists()


def test_fixed_delta_has_no_selection(cli, fast_args, toy_plain, tmp_path):
    out = tmp_path / "out"
    assert _retrieve(cli, fast_args, toy_plain, out, "--delta", "0.9").rc == 0
    assert json.loads((out / REPORT_NAME).read_text())["delta_selection"] is None


def test_auto_in_a_config_file_and_bad_values(cli, fast_args, toy_plain, tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"repo_id": "me/data", "delta": ["auto", 0.9]}))
    assert read_config_file(path)["delta"] == ["auto", 0.9]
    result = _retrieve(cli, fast_args, toy_plain, tmp_path / "o", "--delta", "auto", "--method", "ilid")
    assert result.rc == 2 and "--delta auto" in result.err and "ILID" in result.err
    with pytest.raises(SystemExit):
        _retrieve(cli, fast_args, toy_plain, tmp_path / "o", "--delta", "automatic")
