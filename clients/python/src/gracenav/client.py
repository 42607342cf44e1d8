"""The :class:`Client`: a Zenoh session that talks to navd (proto/README.md)."""

from __future__ import annotations

import json
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Sequence
from datetime import datetime
from types import TracebackType
from typing import Any, Literal

import zenoh

from .errors import NavdTimeout, NavdUnreachable, ProtocolError, TaskEnded, TaskTimeout
from .events import EventStream, EventWatch
from .messages import (
    STATE_CHANGES,
    Event,
    Loops,
    MovingGoal,
    Optimality,
    StartSpec,
    TaskState,
    TaskStatus,
    check_id,
    encode,
    patrol_goal,
    point_goal,
    reply_result,
    status_request,
    submit_request,
    task_list,
    task_status,
)

Mode = Literal["peer", "client"]

DEFAULT_PREFIX = "gracenav"
DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)
# A peer given no listen endpoint would listen on every interface (ZENOH.md).
DEFAULT_PEER_LISTEN = ("tcp/127.0.0.1:0",)
# Reconnection to a silent connect endpoint: first after 0.1 s, then backing off to 2 s.
_RETRY = {"period_init_ms": 100, "period_max_ms": 2000, "period_increase_factor": 2}
# How often wait_for re-reads a task's status even when no event came:
# events are sent best effort, and a lost one must not stall the wait.
_STATUS_POLL = 1.0


def check_prefix(prefix: str) -> str:
    """``prefix`` if it can head every key: chunks separated by ``/``, none
    empty, no wildcards or other characters Zenoh reserves."""
    chunks = prefix.split("/") if isinstance(prefix, str) else [""]
    if any(not c or set(c) & set("*$?#") for c in chunks):
        raise ValueError(f"key prefix must be '/'-separated non-empty chunks without * $ ? #, got {prefix!r}")
    return prefix


def session_config(mode: Mode, connect: Sequence[str], listen: Sequence[str]) -> zenoh.Config:
    """A Zenoh configuration with exactly these endpoints, multicast scouting
    off and no scouting delay, so a session opens in milliseconds (ZENOH.md).
    A peer retries a silent endpoint every 0.1 s at first (zenoh: 1 s), so a
    navd started after the client is found at once."""
    config: zenoh.Config = zenoh.Config()
    for key, value in (
        ("mode", mode),
        ("scouting/multicast/enabled", False),
        ("scouting/delay", 0),
        ("connect/endpoints", list(connect)),
        ("connect/retry", _RETRY),
        ("listen/endpoints", list(listen)),
    ):
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as e:
            raise ValueError(f"zenoh config {key} = {value!r}: {e}") from None
    return config


class Client:
    """A connection to navd under one key prefix.

    ``mode="peer"`` (the default, like navctl) joins as a Zenoh peer: it
    connects to the ``connect`` endpoints (navd itself, or other peers),
    retrying in the background if nothing listens yet, and listens on
    ``listen`` (default: an ephemeral loopback port). ``mode="client"``
    connects to a Zenoh router or to navd and fails at once, with
    :class:`NavdUnreachable`, when nothing listens there.

    ``timeout`` (s) bounds every query, waiting for navd's liveliness token
    included; no answer raises :class:`NavdTimeout`. Use the client as a
    context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        prefix: str = DEFAULT_PREFIX,
        connect: Sequence[str] = DEFAULT_CONNECT,
        mode: Mode = "peer",
        listen: Sequence[str] | None = None,
        timeout: float = 5.0,
    ) -> None:
        if mode not in ("peer", "client"):
            raise ValueError(f'mode must be "peer" or "client", got {mode!r}')
        if isinstance(connect, str) or (listen is not None and isinstance(listen, str)):
            raise TypeError("connect and listen are lists of endpoints, e.g. ['tcp/127.0.0.1:7447']")
        if mode == "client" and listen:
            raise ValueError("a Zenoh client listens nowhere: give listen endpoints only in peer mode")
        self.prefix = check_prefix(prefix)
        self.connect = list(connect)
        self.mode = mode
        self.timeout = timeout
        config = session_config(mode, self.connect, [] if mode == "client" else list(listen or DEFAULT_PEER_LISTEN))
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as e:
            hint = (
                "in client mode something (navd or a zenoh router) must listen there: start it, fix connect, "
                "or use mode='peer'"
                if mode == "client"
                else "check the listen endpoints (is the port free?)"
            )
            raise NavdUnreachable(
                f"cannot open a zenoh {mode} session to {', '.join(self.connect)}: {str(e).rstrip('. ')}; {hint}"
            ) from None
        self._streams: weakref.WeakSet[EventStream] = weakref.WeakSet()
        self._navd_alive = threading.Event()
        self._navd_key = f"{self.prefix}/navd/alive"
        self._alive = self._session.liveliness().declare_subscriber(
            self._navd_key, self._on_navd_alive, history=True
        )

    def _on_navd_alive(self, sample: zenoh.Sample) -> None:
        # The subscription also matches any peer's wildcard token
        # ("gracenav/**"), which says nothing about navd: only navd's own
        # key counts.
        if str(sample.key_expr) != self._navd_key:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            self._navd_alive.set()
        else:
            self._navd_alive.clear()

    # ------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Close every event stream of this client, then the Zenoh session."""
        for stream in list(self._streams):
            stream.close()
        self._alive.undeclare()
        self._session.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # --------------------------------------------------------------- queries

    def wait_for_navd(self, timeout: float | None = None) -> None:
        """Return once navd's liveliness token under this prefix is seen;
        raise :class:`NavdTimeout` after ``timeout`` s (default: the client's)."""
        timeout = self.timeout if timeout is None else timeout
        if not self._navd_alive.wait(timeout):
            raise NavdTimeout(self._no_navd(f"{self.prefix}/navd/alive", timeout))

    def submit_point(
        self,
        robot: str,
        x: float,
        y: float,
        *,
        optimality: Optimality = "fastest",
        start: StartSpec = "now",
        at: datetime | float | None = None,
    ) -> TaskStatus:
        """Send ``robot`` to rest at (x, y) (m, map frame); the new task's status.

        ``start``: ``"now"`` (replaces the robot's current task),
        ``"after_current"`` (queued), or a time; ``at=`` is the same as
        ``start=<time>``: a :class:`~datetime.datetime` or POSIX seconds,
        scheduled until then. Raises :class:`NavdError` if navd refuses.
        """
        request = submit_request(robot, point_goal(x, y), optimality, _start_or_at(start, at))
        return task_status(self._query("task/submit", request), "submit reply")

    def submit_patrol(
        self,
        robot: str,
        goals: Iterable[MovingGoal | tuple[float, float, float, float]],
        *,
        loops: Loops = 1,
        optimality: Optimality = "fastest",
        start: StartSpec = "now",
        at: datetime | float | None = None,
    ) -> TaskStatus:
        """Send ``robot`` through ``goals`` in order, each an (x, y, vx, vy)
        (m, m/s) to pass through, ``loops`` times or ``"forever"``; the new
        task's status. ``start`` and ``at`` as for :meth:`submit_point`."""
        request = submit_request(robot, patrol_goal(goals, loops), optimality, _start_or_at(start, at))
        return task_status(self._query("task/submit", request), "submit reply")

    def cancel(self, task: str) -> TaskStatus:
        """Stop a running, queued or scheduled task; its status afterwards
        (an ended task's final status, unchanged)."""
        return task_status(self._query("task/cancel", {"task": check_id("task", task)}), "cancel reply")

    def status(self, task: str | None = None, robot: str | None = None) -> list[TaskStatus]:
        """The tasks navd knows, oldest first: one task, one robot's, or all.
        Queued and scheduled tasks are among them (``state.is_pending``)."""
        return task_list(self._query("task/status", status_request(task, robot)), "status reply")

    def _query(self, topic: str, request: dict[str, Any]) -> Any:
        """Send ``request`` on ``{prefix}/{topic}``; the ``ok`` of navd's one reply."""
        key = f"{self.prefix}/{topic}"
        deadline = time.monotonic() + self.timeout
        if not self._navd_alive.wait(self.timeout):
            raise NavdTimeout(self._no_navd(key, self.timeout))
        remaining = max(deadline - time.monotonic(), 0.001)
        replies = self._session.get(
            key, payload=encode(request), encoding=zenoh.Encoding.APPLICATION_JSON, timeout=remaining
        )
        for reply in replies:
            if reply.ok is None:
                raise ProtocolError(f"zenoh error reply on {key}: {reply.err.payload.to_string()}")
            return reply_result(reply.ok.payload.to_bytes(), f"navd's reply on {key}")
        raise NavdTimeout(self._no_navd(key, self.timeout))

    def _no_navd(self, key: str, timeout: float) -> str:
        return (
            f"no navd answered on {key} within {timeout:g} s: check that navd runs "
            f"(navd serve --prefix {self.prefix}), that it is reachable at {', '.join(self.connect)} "
            f"and that its --prefix is {self.prefix!r}"
        )

    # ---------------------------------------------------------------- events

    def events(self, robot: str | None = None) -> EventStream:
        """Live events of one robot, or of every robot: an iterator (see
        :class:`EventStream`). Only events published after the call arrive."""
        stream = EventStream(self._session, self._events_key(robot))
        self._streams.add(stream)
        return stream

    def on_event(self, callback: Callable[[Event], None], robot: str | None = None) -> EventWatch:
        """Call ``callback`` with each live event of one robot or all, in a
        thread of its own, until the returned watch is closed."""
        return EventWatch(self.events(robot), callback)

    def _events_key(self, robot: str | None) -> str:
        return f"{self.prefix}/robot/{'*' if robot is None else check_id('robot', robot)}/events"

    def wait_for(self, task: str, states: str | Iterable[str] = "done", timeout: float = 60.0) -> TaskStatus:
        """Wait until ``task`` is in one of ``states`` (e.g. ``"done"``, or
        ``{"running", "paused"}``) and return its status.

        Follows the task's events and re-reads its status on every change of
        state (and every second regardless). Raises :class:`TaskEnded` if it
        ends in another state, :class:`TaskTimeout` after ``timeout`` s.
        """
        wanted = {TaskState(s) for s in ([states] if isinstance(states, str) else states)}
        check_id("task", task)
        deadline = time.monotonic() + timeout
        # Subscribe first, so no change between the first read and the stream is missed.
        with self.events() as stream:
            while True:
                status = self.status(task=task)[0]
                if status.state in wanted:
                    return status
                if status.state.is_final:
                    raise TaskEnded(status)
                if not self._next_change(stream, task, deadline):
                    raise TaskTimeout(status, timeout)

    @staticmethod
    def _next_change(stream: EventStream, task: str, deadline: float) -> bool:
        """Wait for an event that changes ``task``'s state, or for the next
        status poll; ``False`` once ``deadline`` has passed."""
        poll = min(time.monotonic() + _STATUS_POLL, deadline)
        while (left := poll - time.monotonic()) > 0:
            ev = stream.get(timeout=left)
            if ev is not None and ev.task == task and ev.kind in STATE_CHANGES:
                return True
        return time.monotonic() < deadline


def _start_or_at(start: StartSpec, at: datetime | float | None) -> StartSpec:
    """``start``, or the time ``at`` when given (then ``start`` must be left alone)."""
    if at is None:
        return start
    if start != "now":
        raise TypeError("give either start or at, not both")
    return at
