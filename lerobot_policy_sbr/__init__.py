"""Import shim that LeRobot's plugin discovery loads (distribution names starting ``lerobot_policy_``).

Importing it registers what lerobot-sbr adds to LeRobot's registries: the policy types ``baku_sbr``,
``act_sbr`` and ``diffusion_sbr`` (only their configurations are imported here; LeRobot's factory imports
the model when it builds one) and the ``sbr_metaworld`` env type (MetaWorld itself is imported only when an
env is made).
"""

import lerobot_sbr  # noqa: F401
from lerobot_sbr.policies.act_sbr.configuration_act_sbr import ActSbrConfig  # noqa: F401
from lerobot_sbr.policies.baku_sbr.configuration_baku_sbr import BakuSbrConfig  # noqa: F401
from lerobot_sbr.policies.diffusion_sbr.configuration_diffusion_sbr import DiffusionSbrConfig  # noqa: F401
from lerobot_sbr.sim.metaworld_env import SbrMetaWorldEnvConfig  # noqa: F401  (--env.type=sbr_metaworld)
