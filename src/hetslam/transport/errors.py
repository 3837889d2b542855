"""Named errors of the transport layer."""

from hetslam.errors import HetslamError


class WireError(HetslamError):
    """A message on the wire cannot be accepted: wrong encoding, schema, version, or content.

    `code` names the kind (the same names as hetslam.AccelError.Code) so a service can answer with
    it, count it by kind and go on.
    """

    code = "MALFORMED"


class WrongSchemaError(WireError):
    """The encoding names another message type than the key carries."""

    code = "MALFORMED"


class WrongVersionError(WireError):
    """The encoding names the right message type but a schema version this build does not speak."""

    code = "WRONG_VERSION"


class MalformedMessageError(WireError):
    """The bytes do not parse as the message, or a field is inconsistent (array size, transform)."""

    code = "MALFORMED"


class FrameTooLargeError(WireError):
    """A frame's bytes, or the pixels its header claims, are over the receiver's limits
    (hetslam.io.image_limits): refused before it is decoded."""

    code = "TOO_LARGE"


class BadKeyError(WireError):
    """A Zenoh key does not follow the key space (docs/protocol.md)."""


class WorkerPoolError(HetslamError):
    """No worker could serve a job and the local fallback is disabled, or the pool is closed."""


class ServiceConfigError(HetslamError):
    """A service's configuration (YAML, HETSLAM_* environment, CLI flag) has a bad or unknown field."""


class ServiceUnavailableError(HetslamError):
    """A service the caller needs (tracker, mapper, a run's poses) did not answer in time."""
