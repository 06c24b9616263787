"""LeRobot policies of lerobot-sbr, all trained with the per-frame SBR weights of a retrieval output.

* ``baku_sbr``: a BAKU-like transformer (:mod:`lerobot_sbr.policies.baku_sbr`).
* ``act_sbr``: LeRobot's ACT with an SBR-weighted loss (:mod:`lerobot_sbr.policies.act_sbr`).
* ``diffusion_sbr``: LeRobot's Diffusion Policy with an SBR-weighted loss
  (:mod:`lerobot_sbr.policies.diffusion_sbr`).

The weight lookup and the weighted reductions they share are in :mod:`lerobot_sbr.policies.sbr_weights`.
"""
