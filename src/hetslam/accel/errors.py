"""The accel layer's named error."""

from hetslam.errors import HetslamError


class AccelJobError(HetslamError):
    """A job is malformed (shape, dtype, NaN/Inf, sizes, sample sets) or a backend/device cannot run it."""


class AccelResultError(HetslamError):
    """A job's result fails the client's checks (accel/result_checks.py): a worker answered wrong."""
