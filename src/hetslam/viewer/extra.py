"""The viewer extra (`pip install 'hetslam[viewer]'`, rerun-sdk): whether it is installed, and the one
line that says so when a viewing command runs without it (as hetslam.services.extra does for the
services). Nothing else in hetslam needs rerun: a core install runs, only --view, --rerun-save and
`hetslam view` ask for it."""

from __future__ import annotations

import importlib

from hetslam.errors import HetslamError

EXTRA = "viewer"
INSTALL = "pip install 'hetslam[viewer]'"


class ViewerExtraMissing(HetslamError):
    """A viewing command ran where rerun-sdk (the viewer extra) is not installed."""


def import_rerun(command: str):
    """The rerun module, or ViewerExtraMissing naming the command and the extra to install."""
    try:
        return importlib.import_module("rerun")
    except ImportError as exc:  # ModuleNotFoundError, or a broken install
        raise ViewerExtraMissing(f"{command} needs the viewer extra (rerun-sdk: {exc}): {INSTALL}") from None
