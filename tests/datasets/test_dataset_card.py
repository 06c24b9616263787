"""The dataset card of a retrieval output: metadata, licence from the source, paper, figures, and what
survives ``LeRobotDataset.push_to_hub`` (run offline against a fake hub client)."""

from __future__ import annotations

from pathlib import Path

import pytest

from lerobot_sbr.constants import LATENT_MAP_FIGURE, SIMILARITY_FIGURE
from lerobot_sbr.datasets import dataset_card
from lerobot_sbr.datasets.dataset_card import (
    PAPER_TITLE,
    TAGS,
    card_license,
    output_license,
    push_to_hub_kwargs,
    sbr_dataset_card,
    size_category,
    write_card,
)

MISSING = "[More Information Needed]"


def _source(tmp_path: Path, name: str, license_id: str | None) -> dict:
    root = tmp_path / name
    root.mkdir()
    if license_id is not None:
        (root / "README.md").write_text(f"---\nlicense: {license_id}\ntags:\n- LeRobot\n---\n\nA dataset.\n")
    return {"repo_id": f"test/{name}", "root": str(root)}


def _report(source: dict, expert_source: dict | None = None) -> dict:
    return {
        "source": source,
        "expert_source": expert_source,
        "expert_episodes": [0, 1],
        "imperfect_episodes": [2, 3, 4],
        "parameters": {
            "delta": 0.95,
            "k": 10,
            "gamma": 0.9,
            "encoder": "world_model",
            "search": "trace",
            "context_before": 0,
            "context_after": 9,
        },
        "search": {"0.95": {"radius": 0.5, "retrieved_per_step": [3, 2]}},
        "segments": [{"output_episode": 2}],
        "output": {"repo_id": "test/out_sbr", "root": "/nowhere", "num_frames": 12_345, "num_episodes": 3},
    }


def test_size_categories_follow_the_hub_convention():
    assert [size_category(n) for n in (0, 999, 1000, 12_345, 999_999, 5_000_000)] == [
        "n<1K",
        "n<1K",
        "1K<n<10K",
        "10K<n<100K",
        "100K<n<1M",
        "1M<n<10M",
    ]


def test_licence_comes_from_the_source_card(tmp_path):
    assert card_license(_source(tmp_path, "mit", "mit")["root"]) == "mit"
    assert card_license(_source(tmp_path, "none", None)["root"]) is None
    assert output_license(_report(_source(tmp_path, "cc", "cc-by-4.0")))[0] == "cc-by-4.0"
    assert output_license(_report(_source(tmp_path, "bare", None)))[0] == "unknown"
    both = _report(_source(tmp_path, "a", "mit"), _source(tmp_path, "b", "apache-2.0"))
    assert output_license(both)[0] == "other"


def test_card_has_metadata_paper_citation_and_figures(tmp_path):
    report = _report(_source(tmp_path, "src", "mit"), _source(tmp_path, "experts", "mit"))
    path = write_card(tmp_path, report, None, "test/out_sbr")
    card = sbr_dataset_card(report, None, "test/out_sbr")
    data = card.data.to_dict()
    assert data["license"] == "mit"
    assert data["source_datasets"] == ["test/src", "test/experts"]
    assert data["pretty_name"] == "SBR retrieval from test/src"
    assert data["size_categories"] == ["10K<n<100K"]
    assert set(TAGS) <= set(data["tags"]) and "LeRobot" in data["tags"]
    text = path.read_text()
    for line in ("- **Paper:**", "- **License:**", "- **Homepage:**"):
        assert MISSING not in next(x for x in text.splitlines() if x.startswith(line))
    assert PAPER_TITLE in text and "@misc{" in text
    assert f"]({SIMILARITY_FIGURE})" in text and f"]({LATENT_MAP_FIGURE})" in text


class _FakeHub:
    """Stands in for ``huggingface_hub.HfApi`` in ``push_to_hub``: records calls, uploads nothing."""

    calls: list[str] = []

    def __getattr__(self, name):
        def call(*args, **kwargs):
            _FakeHub.calls.append(name)

        return call


@pytest.mark.slow
def test_tags_and_card_text_survive_push_to_hub(main_run, monkeypatch, tmp_path):
    """``push_to_hub`` regenerates the card; with ``push_to_hub_kwargs`` it keeps ours, and ``push_card``
    uploads the full card (with the metadata LeRobot's card has no slot for) afterwards."""
    import lerobot.datasets.lerobot_dataset as lerobot_dataset
    from huggingface_hub import DatasetCard
    from lerobot.datasets import LeRobotDataset

    pushed: list[DatasetCard] = []
    monkeypatch.setattr(lerobot_dataset, "HfApi", _FakeHub)
    monkeypatch.setattr(DatasetCard, "push_to_hub", lambda self, **kw: pushed.append(self))
    report = main_run.report
    dataset = LeRobotDataset(main_run.output_repo_id, root=main_run.output_root)
    dataset.push_to_hub(tag_version=False, **push_to_hub_kwargs(report))
    regenerated = pushed[-1]
    assert set(TAGS) <= set(regenerated.data.tags)
    assert regenerated.data.license == output_license(report)[0]
    description = regenerated.text.split("## Dataset Structure")[0]
    assert PAPER_TITLE in description and MISSING not in description
    write_card(tmp_path, report, dataset.meta.info, dataset.repo_id)  # what retrieve writes beside the data
    dataset_card.push_card(tmp_path, dataset.repo_id)
    full = pushed[-1].data.to_dict()
    assert full["source_datasets"] == [report["source"]["repo_id"]] and "behavior-retrieval" in full["tags"]


# Flavour -> (policy types whose command the card gives, words the card must hold, words it must not).
FLAVOURS = {
    "weighted": (
        ("act_sbr",),
        [
            "Plain `act`, `diffusion`",
            "its 17 weight-0 context frames",
            "Context padding: 0 frame(s) before, 99 after each segment, weight 0 (17 in all), sized for "
            "`act_sbr` (action chunk 100: its chunks stay inside real frames)",
            "-2 context",
            "The other weighted types (`diffusion_sbr`, `baku_sbr`) train on it too",
            "`--output.policy=TYPE`",
        ],
        ["No context frames"],
    ),
    "unweighted": (
        ("act", "diffusion"),
        ["--for-unweighted-policy", "No context frames", "any policy type trains on all of its frames"],
        ["Context padding", "step k, 0 context", "-2 context", "weight-0 context frames as if"],
    ),
}


@pytest.mark.parametrize("flavour", list(FLAVOURS))
def test_card_says_how_to_train_with_each_policy_type(tmp_path, flavour):
    policies, present, absent = FLAVOURS[flavour]
    report = _report(_source(tmp_path, "src", "mit"))
    report["output"] |= {"flavour": flavour, "context_frames": 17 if flavour == "weighted" else 0}
    report["parameters"]["for_unweighted_policy"] = flavour == "unweighted"
    defaults = {"context_before": 0, "context_after": 99, "shape": "action chunk 100"}
    report["parameters"] |= {"policy": "act_sbr", "policy_defaults": defaults, "context_after": 99}
    text = sbr_dataset_card(report, None, "test/out_sbr").text
    for policy in policies:
        command = (
            "lerobot-train --dataset.repo_id=test/out_sbr --dataset.root=/nowhere "
            f"--policy.type={policy} \\\n    --policy.push_to_hub=false"
        )
        assert command in text, policy
    assert text.count("lerobot-train --dataset.repo_id=") == len(policies)
    assert "--policy.pretrained_backbone_weights=null" in text
    for words in present:
        assert words in text, words
    for words in absent:
        assert words not in text, words


def test_card_says_when_the_context_was_set_by_hand_and_reads_old_reports(tmp_path):
    report = _report(_source(tmp_path, "src", "mit"))
    text = sbr_dataset_card(report, None, "test/out_sbr").text  # a report from before output.policy
    assert "--policy.type=baku_sbr" in text and "sized for `" not in text
    defaults = {"context_before": 1, "context_after": 62, "shape": "2 observation steps, horizon 64"}
    report["parameters"] |= {"policy": "diffusion_sbr", "policy_defaults": defaults}
    text = sbr_dataset_card(report, None, "test/out_sbr").text
    assert "--policy.type=diffusion_sbr" in text
    assert "sized for `diffusion_sbr` (2 observation steps, horizon 64 needs 1 before and 62 after" in text


def test_citation_has_year_and_link_and_the_figure_is_explained(tmp_path):
    from lerobot_sbr.datasets.dataset_card import PAPER_URL, SIMILARITY_CAPTION, citation_bibtex
    from lerobot_sbr.inspection.figures import similarity_note

    bibtex = citation_bibtex()
    assert "year          = {2025}" in bibtex and f"url           = {{{PAPER_URL}}}" in bibtex
    assert PAPER_URL == "https://arxiv.org/abs/2503.22524" and bibtex.count("{") == bibtex.count("}")
    text = sbr_dataset_card(_report(_source(tmp_path, "src", "mit")), None, "test/out_sbr").text
    assert SIMILARITY_CAPTION in text and text.index(SIMILARITY_FIGURE) < text.index(SIMILARITY_CAPTION)
    for words in ("exceeds 1", "grew", "step 0", "below δ"):
        assert words in SIMILARITY_CAPTION
    note = similarity_note({"parameters": {"method": "sbr"}})
    assert note is not None and "F > 1" in note and "step 0" in note and "below δ" in note
    assert similarity_note({"parameters": {"method": "ilid"}}) is None


@pytest.mark.parametrize("unweighted", [False, True])
@pytest.mark.parametrize("local", [False, True])
def test_the_two_kinds_of_output_default_to_different_repo_ids_and_folders(tmp_path, unweighted, local):
    from lerobot_sbr.retrieve.command import parse_config
    from lerobot_sbr.retrieve.writing import resolve_output

    def output(unweighted: bool):
        root = ["--root", str(tmp_path / "tea")] if local else []
        flavour = ["--for-unweighted-policy"] * unweighted
        c = parse_config(["--repo-id", "me/tea", *root, "--expert-episodes", "0", *flavour])
        return resolve_output(c.dataset, c.expert, c.priors, c.output)

    repo_id, folder = output(unweighted)
    other_id, other_folder = output(not unweighted)
    suffix = "_sbr_unweighted" if unweighted else "_sbr"
    assert repo_id == f"me/tea{suffix}" and folder.name == f"tea{suffix}"
    assert other_id != repo_id and other_folder != folder
