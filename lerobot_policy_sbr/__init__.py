"""Import shim that LeRobot's plugin discovery loads (distribution names starting ``lerobot_policy_``).

Importing it registers what lerobot-sbr adds to LeRobot's registries.
"""

import lerobot_sbr  # noqa: F401
