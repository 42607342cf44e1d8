"""The exceptions the client raises.

Every one derives from :class:`GracenavError`. Local argument checks raise
the built-in :class:`ValueError` or :class:`TypeError` before anything is
sent.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .messages import TaskStatus


class GracenavError(Exception):
    """Base class of every error this package raises on purpose."""


class NavdError(GracenavError):
    """navd answered with an error reply.

    ``code`` is the protocol's stable error code (``"outside_map"``,
    ``"unknown_task"``, ...; see :class:`gracenav.ErrorCode`): match on it.
    ``message`` is for people and its wording may change.
    """

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class NavdTimeout(GracenavError, TimeoutError):
    """No navd answered in time: it is not running, or it is not reachable
    at the endpoints given, or it serves another key prefix."""


class NavdUnreachable(GracenavError, ConnectionError):
    """The Zenoh session could not be opened (in client mode: nothing listens
    at the ``connect`` endpoints)."""


class ProtocolError(GracenavError):
    """navd sent something this client cannot read: another protocol
    version, or a payload that does not match the documented messages."""


class TaskEnded(GracenavError):
    """:meth:`Client.wait_for` saw the task end in a state it was not waiting
    for (e.g. ``failed`` while waiting for ``done``). ``status`` is its final
    status."""

    def __init__(self, status: TaskStatus) -> None:
        detail = f" ({status.error.code}: {status.error.message})" if status.error else ""
        super().__init__(f"task {status.task} ended {status.state.value}{detail}")
        self.status = status


class TaskTimeout(GracenavError, TimeoutError):
    """:meth:`Client.wait_for` ran out of time. ``status`` is the task's last
    known status."""

    def __init__(self, status: TaskStatus, timeout: float) -> None:
        super().__init__(f"task {status.task} still {status.state.value} after {timeout:g} s")
        self.status = status
