"""Named errors. Every message says what is wrong and where (file, field, job)."""


class HetslamError(Exception):
    """Base of every error hetslam raises on bad input or degenerate data."""


class SettingsError(HetslamError):
    """A settings file is missing, unreadable, or has a missing or mistyped field."""


class DatasetError(HetslamError):
    """A dataset path has an unknown layout, is empty, or holds an unreadable file."""


class FrameError(DatasetError):
    """One frame (image) of a dataset cannot be read."""


class DegenerateGeometryError(HetslamError):
    """A geometric solver got input it cannot solve (too few, collinear or coincident points)."""


class OptimizationError(HetslamError):
    """An optimization problem is ill-posed (no observations, nothing free)."""
