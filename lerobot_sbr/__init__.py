"""lerobot-sbr: state-based behavior retrieval (SBR) for LeRobot datasets.

Packages, from the bottom layer up (each imports only those above it in this list):

- :mod:`lerobot_sbr.constants`, :mod:`lerobot_sbr.errors`: names and the user-facing error (stdlib only).
- :mod:`lerobot_sbr.engine`: the retrieval engine, arrays in and arrays out (numpy + torch, no LeRobot).
- :mod:`lerobot_sbr.frozen_encoders`: R3M and ImageNet ResNet loading, shared by retrieval and the policy.
- :mod:`lerobot_sbr.datasets`: reading and writing LeRobotDatasets, camera features and their cache.
- :mod:`lerobot_sbr.inspection`: Rerun recordings and figures of a retrieval output.
- :mod:`lerobot_sbr.retrieve`: the ``retrieve`` command (options, pipeline, CLI entry).
- :mod:`lerobot_sbr.sim`: toy-reach and MetaWorld datasets, the ``sbr_metaworld`` eval env.
- :mod:`lerobot_sbr.policies`: the ``baku_sbr`` LeRobot policy.
- :mod:`lerobot_sbr.cli`: the ``lerobot-sbr`` parser and dispatch.
"""

__version__ = "0.1.0"
