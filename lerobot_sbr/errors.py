"""User-facing errors of lerobot-sbr."""


class SBRError(ValueError):
    """An input problem the user can fix; the message names the problem and the fix."""


class ParameterError(SBRError):
    """A parameter out of range, raised by the engine, which names parameters and knows no CLI.

    The command layer maps ``parameter`` to its flag with :meth:`for_flag` (the I/O layer raises it too, for
    the parameters of its loaders and writers).

    Attributes:
        parameter: The parameter's name in the engine config (e.g. ``delta``) or the function's.
        use_instead: A value to pass instead, when there is one to suggest (the command layer words it).
    """

    def __init__(self, parameter: str, message: str, use_instead=None):
        super().__init__(message)
        self.parameter = parameter
        self.use_instead = use_instead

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


class DatasetFolderError(ParameterError):
    """A dataset folder (a loader's ``root``) that cannot be read as given, raised by the I/O layer, which
    names the folder and knows no CLI; the command layer names the flag that gave it.

    Attributes:
        parameter: ``root``.
        root: The folder as given (None: the dataset was to come from the hub).
        use_instead: A folder to pass instead (a converted copy of an old-format dataset), or None.
    """

    def __init__(self, root, message: str, use_instead=None):
        super().__init__("root", message, use_instead)
        self.root = root


class MissingFilesError(DatasetFolderError):
    """Data or video files that episodes of a local dataset need are missing or damaged (all of them in one
    message); the command layer says how to leave the affected episodes out, where the run can.

    Attributes:
        affected: The episodes those files hold.
        damaged_data: Whether a data file is damaged (it must be restored or moved before its episodes can be
            left out).
    """

    def __init__(self, root, message: str, affected: set[int], damaged_data: bool):
        super().__init__(root, message)
        self.affected = affected
        self.damaged_data = damaged_data


class FeatureMismatchError(SBRError):
    """Another dataset of a run (an expert dataset, a prior) whose features differ from the main one's,
    raised by the I/O layer; where only names differ, the command layer says how to map them.

    Attributes:
        mapping: The mapping that would fix it: ``camera_map``, ``feature_map`` or ``joint_map`` (None: no
            rename fits).
    """

    def __init__(self, message: str, mapping: str | None = None):
        super().__init__(message)
        self.mapping = mapping


class OutputExistsError(ParameterError):
    """The output folder exists and replacing it was not asked for (parameter ``force``), raised by the I/O
    layer; the command layer names the flag that replaces it and the one that chooses another folder.

    Attributes:
        root: The output folder.
    """

    def __init__(self, root, message: str):
        super().__init__("force", message)
        self.root = root


class StaleOutputError(SBRError):
    """A side file of a retrieval output (``sbr_frames.npz``) that is damaged or from an older lerobot-sbr,
    raised by the I/O layer; the fix is to write the output again, which the command layer words."""
