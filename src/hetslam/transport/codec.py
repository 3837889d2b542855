"""Protocol Buffers messages <-> Zenoh payloads, with the schema version in the Zenoh encoding.

A payload's encoding is `application/protobuf;<full message name>/v<version>`, e.g.
`application/protobuf;hetslam.Pose/v1`. decode() checks the encoding before it parses, so a wrong
type or version is reported as such and not as garbage bytes.
"""

from __future__ import annotations

from google.protobuf.message import DecodeError, Message

from hetslam.transport.errors import MalformedMessageError, WireError, WrongSchemaError, WrongVersionError

PROTOBUF_MIME = "application/protobuf"

# Per message type, the schema version this build writes and reads. Within a version, fields are
# only added (docs/protocol.md); an incompatible change bumps the message's version here.
SCHEMA_VERSION = 1
SCHEMA_VERSIONS: dict[str, int] = {}


def schema_version(msg_type: type[Message]) -> int:
    return SCHEMA_VERSIONS.get(msg_type.DESCRIPTOR.full_name, SCHEMA_VERSION)


def schema_of(msg_type: type[Message]) -> str:
    """hetslam.Pose -> 'hetslam.Pose/v1'."""
    return f"{msg_type.DESCRIPTOR.full_name}/v{schema_version(msg_type)}"


def encoding_of(msg_type: type[Message]) -> str:
    """The Zenoh encoding string of a message type, e.g. 'application/protobuf;hetslam.Pose/v1'."""
    return f"{PROTOBUF_MIME};{schema_of(msg_type)}"


def encoding_of_version(msg_type: type[Message], version: int) -> str:
    """The encoding of a message type at a given version (packed AccelJob: 'hetslam.AccelJob/v2')."""
    return f"{PROTOBUF_MIME};{msg_type.DESCRIPTOR.full_name}/v{version}"


def zenoh_encoding(msg_type: type[Message]):
    """The same as a zenoh.Encoding (zenoh is imported only here, so codecs work without it)."""
    import zenoh

    return zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(schema_of(msg_type))


def encode(msg: Message) -> tuple[bytes, str]:
    """-> (payload bytes, encoding string); pass both to put / reply / get."""
    if not isinstance(msg, Message):
        raise WireError(f"encode: {type(msg).__name__} is not a protobuf message")
    return msg.SerializeToString(), encoding_of(type(msg))


def parse_encoding(encoding) -> tuple[str, str | None, int | None]:
    """'application/protobuf;hetslam.Pose/v1' -> ('application/protobuf', 'hetslam.Pose', 1).

    Accepts a str or a zenoh.Encoding (whose str() has this form). A schema without '/v<N>'
    gives version None.
    """
    text = "" if encoding is None else str(encoding)
    mime, _, schema = text.partition(";")
    if not schema:
        return mime, None, None
    name, _, version = schema.rpartition("/")
    if not name or not version.startswith("v") or not version[1:].isdigit():
        return mime, schema, None
    return mime, name, int(version[1:])


def decode(payload, encoding, expected: type[Message]) -> Message:
    """Check the encoding names `expected` at this build's version, then parse the bytes.

    payload: bytes, bytearray, memoryview or zenoh.ZBytes. Raises WrongSchemaError (another message
    type or not protobuf), WrongVersionError, or MalformedMessageError (bytes that do not parse).
    """
    want_name = expected.DESCRIPTOR.full_name
    want_version = schema_version(expected)
    check_encoding(encoding, expected, want_version)
    data = _as_bytes(payload)
    msg = expected()
    try:
        msg.ParseFromString(data)
    except (DecodeError, ValueError, RuntimeError) as exc:  # RuntimeError: upb's recursion limit
        raise MalformedMessageError(f"{want_name}/v{want_version}: {len(data)} bytes do not parse ({exc})") from None
    return msg


def check_encoding(encoding, expected: type[Message], *versions: int) -> int:
    """The encoding names `expected` at one of `versions` -> that version; else WrongSchemaError
    (not protobuf, another type) or WrongVersionError."""
    want_name = expected.DESCRIPTOR.full_name
    mime, name, version = parse_encoding(encoding)
    speaks = " or ".join(f"v{v}" for v in versions)
    if mime != PROTOBUF_MIME:
        raise WrongSchemaError(f"expected {want_name}/{speaks} as {PROTOBUF_MIME}, got encoding {str(encoding)!r}")
    if name != want_name:
        raise WrongSchemaError(f"expected message {want_name}, got {name or 'no schema name'} (encoding {str(encoding)!r})")
    if version not in versions:
        got = "no version" if version is None else f"v{version}"
        raise WrongVersionError(f"{want_name}: schema {got}, this build speaks {speaks}")
    return version


def payload_bytes(payload) -> bytes | bytearray:
    """A payload's bytes: bytes and bytearray as they are (no copy), zenoh.ZBytes copied out once."""
    if isinstance(payload, (bytes, bytearray)):
        return payload
    return _as_bytes(payload)


def decode_one_of(payload, encoding, expected: tuple[type[Message], ...]) -> Message:
    """For a key that carries several message types (hetslam/run/<run>/keyframes): the type is the
    one the encoding names; anything else is a WrongSchemaError listing what the key accepts."""
    _, name, _ = parse_encoding(encoding)
    for t in expected:
        if t.DESCRIPTOR.full_name == name:
            return decode(payload, encoding, t)
    accepted = ", ".join(schema_of(t) for t in expected)
    raise WrongSchemaError(f"expected one of {accepted}, got encoding {str(encoding)!r}")


def _as_bytes(payload) -> bytes:
    if payload is None:
        return b""
    if isinstance(payload, (bytes, bytearray, memoryview)):
        return bytes(payload)
    to_bytes = getattr(payload, "to_bytes", None)  # zenoh.ZBytes
    if to_bytes is not None:
        return to_bytes()
    raise WireError(f"payload of type {type(payload).__name__} is not bytes")
