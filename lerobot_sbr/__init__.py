"""lerobot-sbr: state-based behavior retrieval (SBR) for LeRobot datasets.

The retrieval engine (:mod:`lerobot_sbr.standardize`, :mod:`lerobot_sbr.world_model`,
:mod:`lerobot_sbr.world_model_training`, :mod:`lerobot_sbr.search`, :mod:`lerobot_sbr.segments`) takes
arrays and returns arrays; only :mod:`lerobot_sbr.dataset_io` and the CLI touch LeRobot.
"""

__version__ = "0.1.0"
