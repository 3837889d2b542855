"""Errors raised by hetslam.features on bad input."""

from hetslam.errors import HetslamError


class FeatureError(HetslamError):
    """Bad input to a feature extractor or matcher (wrong shape, dtype, or parameter out of range)."""
