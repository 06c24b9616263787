"""The dataset card (``README.md``) of a retrieval output, and what ``push_to_hub`` needs to keep it.

LeRobot's :func:`lerobot.datasets.utils.create_lerobot_dataset_card` puts only ``license`` and ``tags`` into
the card's metadata, and :meth:`LeRobotDataset.push_to_hub` regenerates the card with it (default licence
apache-2.0, no tags of ours). This module:

- builds the full card (:func:`sbr_dataset_card`): LeRobot's template and metadata plus ``source_datasets``,
  ``pretty_name``, ``size_categories``, the licence of the source dataset's own card, the paper, a citation
  and the two report figures;
- gives the keyword arguments for ``push_to_hub`` (:func:`push_to_hub_kwargs`) so the card it regenerates
  keeps our tags, licence, description, paper and citation, and re-uploads the full card afterwards
  (:func:`push_card`) so the metadata LeRobot's card has no slot for survives too.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from pathlib import Path

from lerobot_sbr.constants import LATENT_MAP_FIGURE, REPORT_NAME, SIMILARITY_FIGURE, WEIGHTED_POLICIES
from lerobot_sbr.datasets.retrieval_output import PRIOR_ROLE, source_entries

logger = logging.getLogger(__name__)

CARD_NAME = "README.md"
TAGS = ["lerobot-sbr", "sbr", "behavior-retrieval"]
UNKNOWN_LICENSE = "unknown"
HOMEPAGE = "https://github.com/huggingface/lerobot"  # the library the output is a dataset of
PAPER_TITLE = "Robust Offline Imitation Learning Through State-level Trajectory Stitching"
PAPER_AUTHORS = [
    "Shuze Wang",
    "Yunpeng Mei",
    "Hongjie Cao",
    "Yetian Yuan",
    "Gang Wang",
    "Jian Sun",
    "Jie Chen",
]
PAPER_VIDEOS = "https://www.youtube.com/playlist?list=PLUzaZQK4aUT3SER8YY-T_dBnE_ZS9_9_w"
PAPER_ARXIV = "2503.22524"
PAPER_URL = f"https://arxiv.org/abs/{PAPER_ARXIV}"
PAPER_YEAR = 2025
SIMILARITY_CAPTION = (
    "How to read it: the solid curve is F against the expert frames (step 0), the dashed one F at the last "
    "step, against the reference set as it grew (the experts plus every frame retrieved so far), while "
    "d_min, d_max and so the radius δ stands for stay those of step 0. A frame in the grown set is at "
    "distance 0 from it, so F there exceeds 1 (up to d_max / (d_max - d_min)). A frame is retrieved as the "
    "predecessor of a frame whose F is above δ, so retrieved frames are shaded where their own F is still "
    "below δ."
)
# Hub convention (number of rows = frames).
_SIZE_CATEGORIES = [
    (1_000, "n<1K"),
    (10_000, "1K<n<10K"),
    (100_000, "10K<n<100K"),
    (1_000_000, "100K<n<1M"),
    (10_000_000, "1M<n<10M"),
    (100_000_000, "10M<n<100M"),
]


def size_category(num_frames: int) -> str:
    """The hub's ``size_categories`` value for a dataset of ``num_frames`` rows."""
    for bound, name in _SIZE_CATEGORIES:
        if num_frames < bound:
            return name
    return "n>100M"


def card_license(root: str | Path | None) -> str | None:
    """The ``license`` of a dataset's own card (``README.md`` front matter), or None without one."""
    if root is None:
        return None
    path = Path(root) / CARD_NAME
    try:
        text = path.read_text()
    except OSError:
        return None
    front = re.match(r"^---\s*\n(.*?)\n---", text, flags=re.S)
    if front is None:
        return None
    import yaml

    try:
        data = yaml.safe_load(front.group(1)) or {}
    except yaml.YAMLError as e:
        logger.warning("The card of %s has unreadable metadata (%s); its licence is unknown.", root, e)
        return None
    value = data.get("license") if isinstance(data, dict) else None
    return str(value) if value else None


def output_license(report: Mapping) -> tuple[str, str]:
    """The output's licence (that of its source datasets' cards) and a sentence saying where it is from.

    Returns ``unknown`` when no source card states one, ``other`` when the source and a separate expert
    dataset state different ones.
    """
    found = {e.get("repo_id"): card_license(e.get("root")) for e in source_entries(report)}
    stated = {lic for lic in found.values() if lic}
    if not stated:
        return UNKNOWN_LICENSE, (
            "The source dataset's card states no licence, so this one is `unknown`: check the source's terms "
            "before you share it."
        )
    if len(stated) > 1:
        listed = ", ".join(f"`{repo}`: {lic or 'none stated'}" for repo, lic in found.items())
        return "other", f"The source datasets have different licences ({listed}); this output is under both."
    license_id = stated.pop()
    return license_id, f"Licence `{license_id}`, that of the source dataset's card."


def _priors_line(report: Mapping) -> str:
    """The card's line on the datasets retrieved from beside the source (none: empty)."""
    priors = [e for e in source_entries(report) if e["role"] == PRIOR_ROLE]
    if not priors:
        return ""
    counts = report.get("retrieved_by_source") or {}
    listed = ", ".join(
        f"`{e['repo_id']}` ({e['name']}: {counts.get(e['name'], {}).get('retrieved', 0)} frames)"
        for e in priors
    )
    return f"- Also retrieved from: {listed}.\n"


def citation_bibtex() -> str:
    """BibTeX of the SBR paper (its arXiv record: the paper's own text gives no year or identifier)."""
    return (
        f"@misc{{wang{PAPER_YEAR}sbr,\n"
        f"  title         = {{{PAPER_TITLE}}},\n"
        f"  author        = {{{' and '.join(PAPER_AUTHORS)}}},\n"
        f"  year          = {{{PAPER_YEAR}}},\n"
        f"  eprint        = {{{PAPER_ARXIV}}},\n"
        "  archivePrefix = {arXiv},\n"
        f"  url           = {{{PAPER_URL}}},\n"
        f"  note          = {{Videos: {PAPER_VIDEOS}}}\n"
        "}"
    )


def paper_line() -> str:
    """The card's **Paper** entry."""
    return (
        f"{', '.join(PAPER_AUTHORS)}: *{PAPER_TITLE}*, {PAPER_YEAR} ([arXiv:{PAPER_ARXIV}]({PAPER_URL}), "
        f"[videos]({PAPER_VIDEOS}))"
    )


def _stats_line(parameters: Mapping) -> str:
    """Which stats ``meta/stats.json`` holds for the policy's features (``--normalization-stats``)."""
    if parameters.get("normalization_stats", "output") == "output":
        return ""
    return (
        "- Normalisation stats (`meta/stats.json`) of the observation and action features: the source "
        "dataset's, as BC on some of its episodes gets (the output's own stay in `meta/episodes`).\n"
    )


def card_description(report: Mapping, with_figures: bool = True) -> str:
    """Markdown text of the dataset card: how the dataset was made (and the report figures)."""
    p = report["parameters"]
    s = report["search"][str(p["delta"])]
    n_exp, n_imp = len(report["expert_episodes"]), len(report["imperfect_episodes"])
    text = (
        "This dataset was made by lerobot-sbr's state-based behavior retrieval (SBR) from "
        f"`{report['source']['repo_id']}`: its {n_exp} expert episodes, kept whole, plus "
        f"{len(report.get('segments', []))} segments retrieved from {n_imp} imperfect "
        "episodes by a backward search through a learned world-model latent space.\n\n"
        f"- Encoder: `{p['encoder']}`; search `{p['search']}` with δ={p['delta']}, K={p['k']}, "
        f"γ={p['gamma']} (latent radius {s['radius']:.4g}); retrieved frames per step: "
        f"{s['retrieved_per_step']}.\n"
        f"{_context_line(report)}"
        f"{_stats_line(p)}"
        f"{_columns_line(report)}"
        f"{_priors_line(report)}"
        f"- Full parameters, counts and segments: `{REPORT_NAME}`.\n"
        f"- {output_license(report)[1]}\n\n"
        f"{training_section(report)}"
    )
    if with_figures:
        text += (
            "\n\n### What was retrieved\n\n"
            "![F over time for sampled imperfect episodes, retrieved frames shaded by step]"
            f"({SIMILARITY_FIGURE})\n\n{SIMILARITY_CAPTION}"
            f"\n\n![Latents of every frame in 2-D, retrieved frames coloured by step]({LATENT_MAP_FIGURE})"
        )
    return text


def is_unweighted(report: Mapping) -> bool:
    """Whether the output was written with ``--for-unweighted-policy`` (no weight-0 context frames)."""
    output = report.get("output") or {}
    return output.get("flavour") == "unweighted" or bool(report["parameters"].get("for_unweighted_policy"))


def _context_line(report: Mapping) -> str:
    p = report["parameters"]
    if is_unweighted(report):
        return (
            "- No context frames (`--for-unweighted-policy`): only expert and retrieved frames, segments "
            "split where a retrieved run has a hole.\n"
        )
    frames = (report.get("output") or {}).get("context_frames")
    count = f" ({frames} in all)" if frames is not None else ""
    return (
        f"- Context padding: {p['context_before']} frame(s) before, {p['context_after']} after each "
        f"segment, weight 0{count}{_fitted_to(p)}.\n"
    )


def _fitted_to(parameters: Mapping) -> str:
    """What policy the context was sized for (``output.policy``), and whether it covers its defaults."""
    policy, defaults = parameters.get("policy"), parameters.get("policy_defaults")
    if not policy or not defaults:
        return ""
    text = f", sized for `{policy}` ({defaults['shape']}"
    if (parameters["context_before"], parameters["context_after"]) == (
        defaults["context_before"],
        defaults["context_after"],
    ):
        return text + ": its chunks stay inside real frames)"
    return (
        text
        + f" needs {defaults['context_before']} before and {defaults['context_after']} after; set by hand "
        "here)"
    )


def _columns_line(report: Mapping) -> str:
    if is_unweighted(report):
        weights, steps = "1 expert, γ^k retrieved at step k", "-1 expert, k retrieved"
    else:
        weights, steps = "1 expert, γ^k retrieved at step k, 0 context", "-1 expert, -2 context, k retrieved"
    return (
        f"- Per-frame columns: `sbr.weight` ({weights}), `sbr.step` ({steps}), `sbr.source_episode`, "
        "`sbr.source_frame`, `sbr.source_dataset` (index into the report's `sources`).\n"
    )


def _train_command(repo_id: str, root: str, policy: str) -> str:
    return (
        f"lerobot-train --dataset.repo_id={repo_id} --dataset.root={root} --policy.type={policy} \\\n"
        "    --policy.push_to_hub=false"
    )


def training_section(report: Mapping) -> str:
    """The card's "Training on it": the ``lerobot-train`` command of the policy type the context frames were
    sized for (``output.policy``; plain ``act`` and ``diffusion`` for an unweighted output), with
    ``--dataset.root``, the offline flag of ACT/Diffusion, and what other policy types would do."""
    output = report.get("output") or {}
    repo_id, root = output.get("repo_id", "<repo_id>"), output.get("root") or "<local folder>"
    where = (
        f"`--dataset.root` is the folder the dataset is in ({root} where it was written; after a download, "
        f"e.g. `huggingface-cli download {repo_id} --repo-type dataset --local-dir DIR`, that DIR)."
    )
    offline = (
        "Offline, add `--policy.pretrained_backbone_weights=null` to ACT and Diffusion Policy (their "
        "ResNet-18 backbone otherwise downloads ImageNet weights)."
    )
    if is_unweighted(report):
        commands = "\n".join(_train_command(repo_id, root, t) for t in ("act", "diffusion"))
        return (
            "### Training on it\n\n"
            "This output was written with `--for-unweighted-policy` for policies that ignore `sbr.weight`: "
            "it holds no weight-0 context frames, so any policy type trains on all of its frames, e.g.\n\n"
            f"```bash\n{commands}\n```\n\n"
            f"{where} {offline} A weighted type (`act_sbr`, `diffusion_sbr`, `baku_sbr`, from lerobot-sbr) "
            "would also scale each retrieved frame's loss by γ^k. Without context frames the last frames "
            "of a segment train on padded action chunks and have no observation history before them."
        )
    policy = report["parameters"].get("policy") or "baku_sbr"  # reports before output.policy: its 9 after
    others = ", ".join(f"`{t}`" for t in WEIGHTED_POLICIES if t != policy)
    context = output.get("context_frames")
    frames = "its weight-0 context frames" if context is None else f"its {context} weight-0 context frames"
    return (
        "### Training on it\n\n"
        f"Train `{policy}`, the policy type this output's context frames were sized for (it reads "
        "`sbr.weight`; installing lerobot-sbr, the `lerobot_policy_sbr` package, registers it with "
        "`lerobot-train`):\n\n"
        f"```bash\n{_train_command(repo_id, root, policy)}\n```\n\n"
        f"The other weighted types ({others}) train on it too; for one of them retrieve again with "
        "`--output.policy=TYPE`, so that its observation history and action chunk stay inside real frames. "
        "`act_sbr` and `diffusion_sbr` are LeRobot's ACT and Diffusion Policy with their loss weighted by "
        "`sbr.weight` (with all weights 1 they train exactly as the originals); `baku_sbr` is a BAKU-like "
        f"transformer. The weights are read from the local files: {where} {offline}\n\n"
        "**Plain `act`, `diffusion` or any other policy type ignore `sbr.weight` and would train on "
        f"{frames} as if they were demonstrations.** For them, retrieve again with "
        "`--for-unweighted-policy`."
    )


def push_to_hub_kwargs(report: Mapping) -> dict:
    """Keyword arguments of ``LeRobotDataset.push_to_hub`` that make the card it regenerates keep our tags,
    the source's licence, the description, the paper and the citation (LeRobot passes the rest of its
    keyword arguments to the card template)."""
    return {
        "tags": list(TAGS),
        "license": output_license(report)[0],
        "dataset_description": card_description(report),
        "url": HOMEPAGE,
        "paper": paper_line(),
        "citation_bibtex": citation_bibtex(),
    }


def sbr_dataset_card(report: Mapping, dataset_info, repo_id: str):
    """The full card of a retrieval output (a ``huggingface_hub.DatasetCard``).

    Args:
        report: The retrieval report (``source``, ``parameters``, ``search``, ``output``...).
        dataset_info: The output's ``meta.info`` (shown as the dataset structure).
        repo_id: The output's repo id.
    """
    from huggingface_hub import DatasetCard
    from lerobot.datasets import create_lerobot_dataset_card

    kwargs = push_to_hub_kwargs(report)
    card = create_lerobot_dataset_card(dataset_info=dataset_info, repo_id=repo_id, **kwargs)
    data = card.data
    data.source_datasets = [e["repo_id"] for e in source_entries(report)]
    data.pretty_name = f"SBR retrieval from {report['source']['repo_id']}"
    data.size_categories = [size_category(int(report.get("output", {}).get("num_frames", 0)))]
    return DatasetCard(f"---\n{data.to_yaml()}\n---\n{card.text}")


def write_card(folder: str | Path, report: Mapping, dataset_info, repo_id: str) -> Path:
    """Writes the card to ``folder/README.md``; returns its path."""
    path = Path(folder) / CARD_NAME
    sbr_dataset_card(report, dataset_info, repo_id).save(path)
    return path


def push_card(root: str | Path, repo_id: str, branch: str | None = None) -> None:
    """Uploads the card written beside the output, after ``push_to_hub`` replaced it with LeRobot's."""
    from huggingface_hub import DatasetCard

    DatasetCard.load(Path(root) / CARD_NAME).push_to_hub(
        repo_id=repo_id, repo_type="dataset", revision=branch
    )
