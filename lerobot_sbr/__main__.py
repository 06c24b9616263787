"""`python -m lerobot_sbr` (what `accelerate launch -m lerobot_sbr ...` runs): the `lerobot-sbr` command."""

import sys

from lerobot_sbr.cli import main

sys.exit(main())
