"""`retrieve` over several processes (``accelerate launch``, or ``torchrun``): each process computes the
camera features of its share of the episodes into the feature cache, process 0 joins them and runs the rest
of the pipeline (world model, search, write) alone, as one process would."""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass

import torch

from lerobot_sbr.datasets.camera_features import (
    ImageFeatureOptions,
    cache_camera_shard,
    merge_camera_shards,
)
from lerobot_sbr.datasets.reading import SourceData
from lerobot_sbr.retrieve.input_errors import CAMERA_FLAGS, flags_for

logger = logging.getLogger(__name__)


@dataclass
class ProcessGroup:
    """This process's place among the launched ones.

    Attributes:
        rank: This process's index (0 runs the pipeline after the features).
        world: Number of processes.
        device: This process's device (``cuda:<local rank>`` on GPUs).
        state: accelerate's ``PartialState`` (its ``wait_for_everyone`` is the barrier).
    """

    rank: int
    world: int
    device: str
    state: object

    def wait(self) -> None:
        """Blocks until every process gets here."""
        self.state.wait_for_everyone()


def launched_group(device: str) -> ProcessGroup | None:
    """The process group when this process is one of several a launcher started (``WORLD_SIZE`` > 1),
    set up with accelerate (gloo on the CPU, NCCL on GPUs); None for a plain run."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return None
    from accelerate import PartialState

    cpu = torch.device(device).type == "cpu"
    state = PartialState(cpu=cpu)
    return ProcessGroup(state.process_index, state.num_processes, device if cpu else str(state.device), state)


def embed_shards(sources: list[SourceData], image: ImageFeatureOptions, group: ProcessGroup) -> dict:
    """Every process: the camera features of its episodes of each source, into the cache; then process 0
    joins the shards into whole-dataset entries, which the pipeline's load then finds.

    Returns:
        The camera stats of this process's shard, with ``processes``.
    """
    image = dataclasses.replace(image, device=group.device, progress=image.progress and group.rank == 0)
    stats: dict = {"processes": group.world}
    for source in sources:
        with flags_for(CAMERA_FLAGS):
            shard = cache_camera_shard(source, image, group.rank, group.world)
        for key, value in shard.items():
            stats[key] = stats.get(key, 0) + value
    group.wait()
    if group.rank == 0:
        for source in sources:
            merge_camera_shards(source, image, group.world)
        logger.info("Camera features of %d processes joined in the feature cache.", group.world)
    return stats
