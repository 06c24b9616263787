"""`--push-to-hub` uploads the written dataset with LeRobot's push_to_hub (recorded: the hub is offline)."""

import json

from conftest import FAST_ARGS, run_cli
from huggingface_hub import DatasetCard
from lerobot.datasets import LeRobotDataset


def test_push_to_hub_uploads_the_written_dataset_with_its_card(toy_plain, tmp_path, monkeypatch):
    calls = []

    def record(self, **kwargs):
        calls.append({"repo_id": self.repo_id, "root": self.root, **kwargs})

    monkeypatch.setattr(LeRobotDataset, "push_to_hub", record)
    cards = []
    monkeypatch.setattr(
        DatasetCard, "push_to_hub", lambda self, repo_id, **kw: cards.append((repo_id, str(self), kw))
    )
    out = tmp_path / "pushed"
    result = run_cli(
        [
            "retrieve",
            *toy_plain.args(),
            *FAST_ARGS,
            "--expert-episodes",
            "0-2",
            "--delta",
            "0.9",
            "--output-root",
            str(out),
            "--output-repo-id",
            "me/pushed_sbr",
            "--push-to-hub",
        ]
    )
    assert result.rc == 0, result.err
    assert len(calls) == 1
    call = calls[0]
    assert call["repo_id"] == "me/pushed_sbr" and call["root"].resolve() == out.resolve()
    report = json.loads((out / "sbr_report.json").read_text())
    assert "state-based behavior retrieval" in call["dataset_description"]
    assert f"δ={report['parameters']['delta']}" in call["dataset_description"]
    assert "lerobot-sbr" in call["tags"]
    # Our card goes up after LeRobot's regenerated one, with its tags and the source datasets.
    assert len(cards) == 1 and cards[0][0] == "me/pushed_sbr"
    assert "behavior-retrieval" in cards[0][1] and "source_datasets" in cards[0][1]


def test_no_push_without_the_flag(toy_plain, tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(LeRobotDataset, "push_to_hub", lambda self, **kw: calls.append(kw))
    result = run_cli(
        [
            "retrieve",
            *toy_plain.args(),
            *FAST_ARGS,
            "--expert-episodes",
            "0-2",
            "--delta",
            "0.9",
            "--output-root",
            str(tmp_path / "local"),
        ]
    )
    assert result.rc == 0, result.err
    assert calls == []
