"""`retrieve --max-retrieved-share`: the retrieved frames' weights scaled to a share of the total."""

import json

import numpy as np
import pytest
from conftest import output_frames

from lerobot_sbr.constants import REPORT_NAME, STEP_KEY, WEIGHT_KEY

ARGS = ["--expert-episodes", "0-2", "--delta", "0.9", "--gamma", "0.8"]


def _share(frames) -> float:
    step, weight = frames[STEP_KEY].to_numpy(), frames[WEIGHT_KEY].to_numpy().astype(np.float64)
    retrieved = weight[step >= 0].sum()
    return retrieved / (retrieved + weight[step == -1].sum())


def test_retrieved_weights_are_capped_at_the_share(cli, fast_args, toy_plain, tmp_path):
    outs, reports = {}, {}
    for name, extra in (("plain", []), ("capped", ["--max-retrieved-share", "0.1"])):
        out = tmp_path / name
        result = cli(["retrieve", *toy_plain.args(), *ARGS, *fast_args, "--output-root", out, *extra])
        assert result.rc == 0, result.err
        outs[name], reports[name] = output_frames(out), json.loads((out / REPORT_NAME).read_text())
    plain, capped = outs["plain"], outs["capped"]
    assert _share(plain) > 0.1  # the toy retrieves enough for the cap to bite
    np.testing.assert_array_equal(plain[STEP_KEY].to_numpy(), capped[STEP_KEY].to_numpy())
    step = capped[STEP_KEY].to_numpy()
    np.testing.assert_allclose(capped[WEIGHT_KEY].to_numpy()[step == -1], 1.0)  # expert frames keep weight 1
    ratio = capped[WEIGHT_KEY].to_numpy()[step >= 0] / plain[WEIGHT_KEY].to_numpy()[step >= 0]
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-5)  # one factor for every retrieved frame
    assert ratio[0] < 1
    np.testing.assert_allclose(_share(capped), 0.1, rtol=1e-4)
    assert reports["capped"]["parameters"]["max_retrieved_share"] == 0.1
    np.testing.assert_allclose(reports["capped"]["output"]["retrieved_weight_share"], 0.1, atol=1e-3)
    np.testing.assert_allclose(reports["plain"]["output"]["retrieved_weight_share"], _share(plain), atol=1e-3)
    assert "The retrieved frames carry 10% of the total sbr.weight" in result.out


@pytest.mark.parametrize(
    "extra",
    [[], ["--min-expert-frame-share", "0.8"], ["--max-retrieved-share", "0.2"], ["--action-agreement"]],
    ids=["paper", "copies", "cap", "agreement"],
)
def test_dry_run_shows_each_deltas_weight_share(cli, fast_args, toy_plain, tmp_path, extra):
    base = ["retrieve", *toy_plain.args(), "--expert-episodes", "0-2", "--gamma", "0.8", *fast_args, *extra]
    result = cli([*base, "--delta", "0.5", "0.9", "--dry-run", "--output-root", tmp_path / "dry"])
    assert result.rc == 0, result.err
    header, *rows = [line for line in result.out.splitlines() if "retrieved per step" in line or "%" in line]
    assert "weight share" in header and [row.split()[0] for row in rows] == ["0.5", "0.9"]
    dry_share = float(rows[1].split("%")[0].split()[-1])
    assert cli([*base, "--delta", "0.9", "--output-root", tmp_path / "out"]).rc == 0
    output = json.loads((tmp_path / "out" / REPORT_NAME).read_text())["output"]
    if extra and extra[0] == "--min-expert-frame-share":
        assert output["expert_copies"] > 1  # the dry run has to count every copy to agree
    assert abs(dry_share - 100 * output["retrieved_weight_share"]) <= 0.5  # the table rounds to whole percent


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--max-retrieved-share", "0"], "(0, 1]"),
        (["--max-retrieved-share", "1.5"], "(0, 1]"),
        (["--max-retrieved-share", "0.5", "--for-unweighted-policy"], "ignores"),
    ],
)
def test_bad_shares_are_refused(cli, fast_args, toy_plain, tmp_path, extra, words):
    out = tmp_path / "out"
    result = cli(["retrieve", *toy_plain.args(), *ARGS, *fast_args, "--output-root", out, *extra])
    assert result.rc == 2 and "--max-retrieved-share" in result.err and words in result.err, result.err
    assert "Traceback" not in result.err and not out.exists()
