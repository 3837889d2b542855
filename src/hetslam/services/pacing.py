"""How a feed paces its frames. Apart from hetslam.services.feed (which needs protobuf) so that the
command line can offer the choices before it knows the services extra is installed."""

RATES = ("native", "max")  # native: the source's frame rate, stale frames dropped; max: as fast as accepted
