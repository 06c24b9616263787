"""The ILID-style baseline: selection by resulting states, on hand-built cases and through the CLI."""

import json

import numpy as np
import pytest
from conftest import FAST_ARGS, run_cli

from lerobot_sbr.constants import NOT_RETRIEVED
from lerobot_sbr.engine.ilid import IlidConfig, ilid_select, select_by_resulting_states
from lerobot_sbr.errors import ParameterError


def test_selection_by_resulting_states_by_hand():
    expert_like = np.array([False, False, False, True, False, False, True])
    episodes = np.array([0, 0, 0, 0, 0, 1, 1])
    step, weight = select_by_resulting_states(expert_like, episodes, k=2, gamma=0.5)
    # frame 2 reaches an expert-like state in 1 step, frame 1 in 2; frame 0 would need 3 > K;
    # frame 4's next frames belong to another episode; frame 5 reaches frame 6.
    assert step.tolist() == [NOT_RETRIEVED, 1, 0, NOT_RETRIEVED, NOT_RETRIEVED, 0, NOT_RETRIEVED]
    np.testing.assert_allclose(weight, [0, 0.5, 1, 0, 0, 1, 0])


def test_discriminator_finds_the_frames_leading_into_the_expert_region():
    rng = np.random.default_rng(0)
    expert = rng.normal(0, 0.1, size=(300, 2))
    walk_in = np.stack([np.linspace(4, 0, 20), np.zeros(20)], axis=1)  # ends inside the expert region
    far = rng.normal(4, 0.3, size=(20, 2))  # never comes near
    imperfect = np.concatenate([walk_in, far])
    episodes = np.repeat([0, 1], 20)
    result = ilid_select(expert, imperfect, episodes, IlidConfig(k=3, steps=300), progress=False)
    selected = np.flatnonzero(result.step != NOT_RETRIEVED)
    assert len(selected) > 0 and np.all(selected < 20), selected
    assert result.expert_like[19] and not result.expert_like[20:].any()


@pytest.mark.parametrize(
    ("field", "value"), [("k", 0), ("gamma", 0.0), ("gamma", 1.5), ("threshold", 0.0), ("threshold", 1.0)]
)
def test_bad_config_raises_on_construction_naming_the_field(field, value):
    with pytest.raises(ParameterError) as error:
        IlidConfig(**{field: value})
    assert error.value.parameter == field
    assert field in str(error.value) and "--" not in str(error.value)
    config = IlidConfig()
    config.validate()
    object.__setattr__(config, field, value)
    with pytest.raises(ParameterError):
        config.validate()


def test_cli_method_ilid_writes_a_dataset(toy_plain, tmp_path):
    out = tmp_path / "ilid"
    result = run_cli(
        [
            "retrieve",
            *toy_plain.args(),
            *FAST_ARGS,
            "--expert-episodes",
            "0-2",
            "--method",
            "ilid",
            "--k",
            "5",
            "--ilid-threshold",
            "0.2",
            "--output-root",
            str(out),
        ]
    )
    assert result.rc == 0, result.err
    report = json.loads((out / "sbr_report.json").read_text())
    assert report["parameters"]["method"] == "ilid"
    assert sum(report["search"][str(report["parameters"]["delta"])]["retrieved_per_step"]) > 0
