"""How a feed paces its frames. Apart from hetslam.services.feed (which needs protobuf) so that the
command line can offer the choices before it knows the services extra is installed."""

# realtime: the source's frame rate (its timestamps), stale frames dropped, as a camera delivers them;
# max: as fast as the pipeline accepts; native: realtime's earlier name, still accepted
RATES = ("realtime", "max", "native")


def is_camera(source: str) -> bool:
    """A camera index ("N" or "camera:N") rather than a dataset folder or video file."""
    return source.isdigit() or source.startswith("camera:")


def default_rate(source: str) -> str:
    """realtime for a camera (it cannot wait), max for recorded data (every frame tracked)."""
    return "realtime" if is_camera(source) else "max"


def paced(rate: str) -> bool:
    return rate in ("realtime", "native")
