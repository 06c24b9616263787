"""User-facing errors of lerobot-sbr."""


class SBRError(ValueError):
    """An input problem the user can fix; the message names the problem and the fix."""


class ParameterError(SBRError):
    """A parameter out of range, raised by the engine, which names parameters and knows no CLI.

    The command layer maps ``parameter`` to its flag with :meth:`for_flag`.

    Attributes:
        parameter: The parameter's name in the engine config (e.g. ``delta``).
    """

    def __init__(self, parameter: str, message: str):
        super().__init__(message)
        self.parameter = parameter

    def for_flag(self, flag: str) -> SBRError:
        """The same message, prefixed with the command-line flag that sets the parameter."""
        return SBRError(f"{flag}: {self}")


class FeatureNotFoundError(SBRError):
    """A dataset lacks a feature the run needs (``observation.state``, ``action``), raised by the I/O layer,
    which knows no CLI; the command layer words how to map another feature to it.

    Attributes:
        feature: The feature's name in the output (LeRobot's, e.g. ``observation.state``).
        candidates: The dataset's features that could be it, best first.
    """

    def __init__(self, feature: str, candidates: list[str], message: str):
        super().__init__(message)
        self.feature = feature
        self.candidates = candidates
