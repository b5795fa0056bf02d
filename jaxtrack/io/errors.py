"""Exceptions of ``jaxtrack.io``: every failure a user can cause with a file or an argument
raises one of these, with a message that names the file, topic, frame or joint."""

from __future__ import annotations

__all__ = [
    "JaxtrackIOError",
    "McapFormatError",
    "TopicError",
    "MessageDecodeError",
    "JointMappingError",
    "TransformError",
]

from ..errors import JaxtrackIOError  # noqa: F401  (base of all of these: a JaxtrackError and a ValueError)


class McapFormatError(JaxtrackIOError):
    """The file is not a readable MCAP: empty, garbage, truncated, unfinished, or corrupt."""


class TopicError(JaxtrackIOError):
    """A requested topic does not exist, has the wrong type, or carries no messages."""


class MessageDecodeError(JaxtrackIOError):
    """A message could not be decoded (wrong message encoding, schema or payload)."""


class JointMappingError(JaxtrackIOError):
    """The recording's joint states lack joints the robot needs."""


class TransformError(JaxtrackIOError):
    """A sensor frame cannot be connected to the robot's base frame through TF."""
