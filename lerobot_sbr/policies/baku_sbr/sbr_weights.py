"""Re-export: the SBR weight lookup, shared by the weighted policies, is in
:mod:`lerobot_sbr.policies.sbr_weights`.
"""

from lerobot_sbr.policies.sbr_weights import SbrWeightLookup, read_sbr_weights

__all__ = ["SbrWeightLookup", "read_sbr_weights"]
