"""The services extra (`pip install 'hetslam[services]'`): whether it is installed, and the one line
that says so when a service command runs without it.

The in-process commands (run, demo, sim, eval, accel, bench, vocab) need none of it; the commands
that start or talk to services (up, feed, run-services, run --services) check first, so a core-only
install answers with the extra to install instead of an ImportError from deep inside protobuf."""

from __future__ import annotations

import importlib.util

from hetslam.errors import HetslamError

EXTRA = "services"
INSTALL = "pip install 'hetslam[services]'"
# import name -> distribution of pyproject.toml's services extra
MODULES = {
    "zenoh": "eclipse-zenoh",
    "google.protobuf": "protobuf",
    "fastapi": "fastapi",
    "uvicorn": "uvicorn",
    "pydantic_settings": "pydantic-settings",
}


class ServicesExtraMissing(HetslamError):
    """A service command ran where the services extra is not installed."""


def _installed(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # a missing parent package ("google" of google.protobuf)
        return False


def missing_distributions() -> list[str]:
    """The services extra's distributions whose modules cannot be found, in pyproject order."""
    return [dist for module, dist in MODULES.items() if not _installed(module)]


def require_services_extra(command: str) -> None:
    """Raise ServicesExtraMissing (one line: the command, what is missing, what to install)."""
    missing = missing_distributions()
    if missing:
        raise ServicesExtraMissing(f"{command} needs the services extra ({', '.join(missing)} not installed): {INSTALL}")
