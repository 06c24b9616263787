"""Import shim that LeRobot's plugin discovery loads (distribution names starting ``lerobot_policy_``).

Importing it registers what lerobot-sbr adds to LeRobot's registries: the ``baku_sbr`` policy type (only
its configuration is imported here; LeRobot's factory imports the model when it builds one) and the
``sbr_metaworld`` env type (MetaWorld itself is imported only when an env is made).
"""

import lerobot_sbr  # noqa: F401
from lerobot_sbr.policies.baku_sbr.configuration_baku_sbr import BakuSbrConfig  # noqa: F401
from lerobot_sbr.sim.metaworld_env import SbrMetaWorldEnvConfig  # noqa: F401  (--env.type=sbr_metaworld)
