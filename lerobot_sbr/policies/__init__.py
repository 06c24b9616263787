"""LeRobot policies of lerobot-sbr. ``baku_sbr``: :mod:`lerobot_sbr.policies.baku_sbr`."""
