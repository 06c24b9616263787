"""`retrieve --action-agreement`: retrieved frames' weights scaled by their actions' fit to experts'."""

import json

import numpy as np
from conftest import output_frames

from lerobot_sbr.constants import REPORT_NAME, STEP_KEY, WEIGHT_KEY

ARGS = ["--expert-episodes", "0-2", "--delta", "0.9", "--gamma", "0.8"]


def test_weights_shrink_by_action_agreement(cli, fast_args, toy_plain, tmp_path):
    outs = {}
    for name, extra in (("plain", []), ("agree", ["--action-agreement"])):
        out = tmp_path / name
        result = cli(["retrieve", *toy_plain.args(), *ARGS, *fast_args, "--output-root", out, *extra])
        assert result.rc == 0, result.err
        outs[name] = output_frames(out)
    assert json.loads((tmp_path / "agree" / REPORT_NAME).read_text())["parameters"]["action_agreement"]
    plain, agree = outs["plain"], outs["agree"]
    np.testing.assert_array_equal(plain[STEP_KEY].to_numpy(), agree[STEP_KEY].to_numpy())
    step = agree[STEP_KEY].to_numpy()
    w_plain, w_agree = plain[WEIGHT_KEY].to_numpy(), agree[WEIGHT_KEY].to_numpy()
    np.testing.assert_allclose(w_agree[step == -1], 1.0)  # expert frames keep weight 1
    retrieved = step >= 0
    np.testing.assert_allclose(w_plain[retrieved], 0.8 ** step[retrieved], rtol=1e-6)
    assert (w_agree[retrieved] <= w_plain[retrieved] + 1e-6).all()
    assert (w_agree[retrieved] < 0.99 * w_plain[retrieved]).any()
