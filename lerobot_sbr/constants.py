"""lerobot-sbr's own names: output columns, step codes, the files beside an output (stdlib only).

LeRobot's names (``OBS_STATE``, ``ACTION``, ``OBS_ENV_STATE``, ``OBS_IMAGES``, ``IMAGENET_STATS``) come from
:mod:`lerobot.utils.constants`; only the modules that read LeRobot datasets import them.
"""

# Per-frame columns of a retrieval output.
WEIGHT_KEY = "sbr.weight"
STEP_KEY = "sbr.step"
SOURCE_EPISODE_KEY = "sbr.source_episode"
SOURCE_FRAME_KEY = "sbr.source_frame"
SOURCE_DATASET_KEY = "sbr.source_dataset"  # index into the report's ``sources``

# Values of a frame's step: k >= 0 is retrieved at search step k.
NOT_RETRIEVED = -1  # in the search's per-imperfect-frame result
EXPERT_STEP = -1  # in an output dataset: a frame of an expert episode
CONTEXT_STEP = -2  # in an output dataset: padding or a hole inside a segment (weight 0)

# Files written beside the output dataset.
REPORT_NAME = "sbr_report.json"
ARRAYS_NAME = "sbr_frames.npz"
SIMILARITY_FIGURE = "sbr_similarity.png"
LATENT_MAP_FIGURE = "sbr_latent_map.png"

# Policy types of this plugin whose training loss is weighted by WEIGHT_KEY.
WEIGHTED_POLICIES = ("act_sbr", "diffusion_sbr", "baku_sbr")
