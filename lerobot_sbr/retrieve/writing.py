"""Where the output of `lerobot-sbr retrieve` goes (:func:`handle_target`, checked before any work), how
it is written (:func:`handle_write`: staged, then moved into place) and pushed (:func:`handle_push`)."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import NamedTuple

from lerobot_sbr.datasets.dataset_card import push_card, push_to_hub_kwargs, write_card
from lerobot_sbr.datasets.retrieval_output import RetrievalArrays, RetrievalReport
from lerobot_sbr.datasets.staging import check_output_location, recover_leftovers, staged_output
from lerobot_sbr.datasets.writing import OutputEpisode, write_dataset
from lerobot_sbr.errors import SBRError
from lerobot_sbr.inspection.figures import write_report_figures
from lerobot_sbr.retrieve.config import DatasetConfig, ExpertConfig, OutputConfig, PriorsConfig
from lerobot_sbr.retrieve.input_errors import OUTPUT_FLAGS, flags_for
from lerobot_sbr.retrieve.input_folders import input_folders, overlaps
from lerobot_sbr.retrieve.pool import Pool

logger = logging.getLogger(__name__)


class OutputTarget(NamedTuple):
    """Where the output goes: its repo id, its folder, and the parent folders created for it (removed if
    the run fails)."""

    repo_id: str
    root: Path
    created_parents: list[Path]


def resolve_output(
    dataset: DatasetConfig, expert: ExpertConfig, priors: PriorsConfig, output: OutputConfig
) -> tuple[str, Path]:
    """The output repo id and folder: ``<repo_id>_sbr`` and ``<root>_sbr`` (or the LeRobot cache); with
    ``output.for_unweighted_policy`` ``_sbr_unweighted`` (:attr:`OutputConfig.suffix`).

    The output may not be, contain or lie inside an input dataset's folder: replacing it (with
    ``--output.force``) would delete data that retrieval only reads.
    """
    from lerobot.utils.constants import HF_LEROBOT_HOME

    repo_id = output.default_repo_id(dataset)
    inputs = input_folders(dataset, expert, priors)
    if output.root:
        root = Path(output.root).resolve()
    elif dataset.root:
        source = next(iter(inputs.values()))
        root = source.with_name(source.name + output.suffix)
    else:
        root = (Path(HF_LEROBOT_HOME) / repo_id).resolve()
    for name, folder in inputs.items():
        if overlaps(root, folder):
            raise SBRError(
                f"The output folder {root} would overwrite the input: it is, holds or lies inside the {name} "
                f"at {folder}, which retrieval never modifies. Choose an --output.root (--output-root) "
                "outside it."
            )
    if repo_id == dataset.repo_id:
        raise SBRError(f"The output repo id equals the input's ({repo_id}); choose another --output.repo_id.")
    return repo_id, root


def handle_target(
    dataset: DatasetConfig, expert: ExpertConfig, priors: PriorsConfig, output: OutputConfig
) -> OutputTarget:
    """The output repo id and folder, checked before any work: leftovers of killed runs on it are cleaned
    up, and the folder must be new (or ``--output.force``) and creatable."""
    repo_id, root = resolve_output(dataset, expert, priors, output)
    recover_leftovers(root)
    with flags_for(OUTPUT_FLAGS):
        return OutputTarget(repo_id, root, check_output_location(root, output.force))


def handle_write(
    target: OutputTarget,
    pool: Pool,
    episodes: list[OutputEpisode],
    report: RetrievalReport,
    arrays: RetrievalArrays,
    output: OutputConfig,
    source_stats: dict | None,
    timings: dict[str, float],
    started: float,
) -> None:
    """Writes the dataset, the report, the frame arrays, the figures and the card into a staging folder,
    then moves it to the output folder (nothing is left behind on an error).

    Args:
        target: The output repo id and folder, and the parent folders created for it.
        pool: The rows; the expert source's dataset is the template of the output's features.
        episodes: The output episodes, in order.
        report: The report; gets the timings before it is saved.
        arrays: The per-frame arrays.
        output: ``force``, ``progress`` and ``reencode``.
        source_stats: Stats for the output's meta/stats.json to take (None: its own frames').
        timings: Seconds per step so far; gets ``write`` and ``total``.
        started: When the run started (``time.perf_counter``).
    """
    repo_id, root, created_parents = target
    written = time.perf_counter()
    with flags_for(OUTPUT_FLAGS), staged_output(root, output.force, created_parents) as stage:
        dataset = write_dataset(
            repo_id,
            stage,
            episodes,
            pool.experts,
            output.progress,
            reencode=output.reencode,
            source_stats=source_stats,
        )
        timings["write"] = time.perf_counter() - written
        timings["total"] = time.perf_counter() - started
        report.timings_s = {k: round(v, 3) for k, v in timings.items()}
        report.save(stage)
        arrays.save(stage)
        write_report_figures(stage, report, arrays)
        write_card(stage, report, dataset.meta.info, report.output["repo_id"])
    logger.debug("Wrote %d episodes of %s to %s", len(episodes), repo_id, root)


def handle_push(
    target: OutputTarget, report: RetrievalReport, branch: str | None, private: bool
) -> str | None:
    """Uploads the written dataset to the hub with its card.

    Returns:
        None, or what went wrong (offline, no token, no permission...): the local output stays as written.
    """
    from lerobot.datasets import LeRobotDataset

    repo_id, root, _ = target
    try:
        dataset = LeRobotDataset(repo_id, root=root)
        dataset.push_to_hub(branch=branch, private=private, **push_to_hub_kwargs(report))
        push_card(root, repo_id, branch)
    except Exception as e:  # huggingface_hub raises many kinds: offline, HTTP, auth, repo errors
        hint = (
            "unset HF_HUB_OFFLINE and retry"
            if "offline" in f"{type(e).__name__} {e}".lower()
            else "check the network and `huggingface-cli login`"
        )
        return (
            f"--push-to-hub could not upload {root} as {repo_id}: {type(e).__name__}: {e}. The dataset is "
            f"written locally; {hint}, then upload it with `huggingface-cli upload {repo_id} {root} "
            "--repo-type dataset`."
        )
    return None
