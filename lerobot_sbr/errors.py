"""User-facing errors of lerobot-sbr."""


class SBRError(ValueError):
    """An input problem the user can fix; the message names the problem and the fix."""
