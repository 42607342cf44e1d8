"""The protocol's messages as Python types, and their JSON (proto/README.md).

Requests are built as dicts by the ``*_request`` functions, which check only
what the JSON Schemas in ``proto/schema/`` say (id patterns, number types,
enum values, ``loops`` ≥ 1); navd judges everything else and answers with an
error code. Replies and events decode into frozen dataclasses.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields
from datetime import datetime
from enum import Enum
from typing import Any, ClassVar, Literal, TypeVar

from .errors import NavdError, ProtocolError

SCHEMA_VERSION = 2
"""The protocol version every payload carries as ``"schema"``."""

_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
_LOOPS_MAX = 4_294_967_295


class _StrEnum(str, Enum):
    """An enum of strings that prints as its value (as 3.11's StrEnum)."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, spec: str) -> str:
        return format(str(self.value), spec)


class TaskState(_StrEnum):
    """A task's life: ``queued``/``scheduled`` → ``running`` ⇄ ``paused`` →
    ``done``, ``failed`` or ``cancelled``. Compares equal to its string."""

    QUEUED = "queued"
    SCHEDULED = "scheduled"
    RUNNING = "running"
    PAUSED = "paused"
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"

    @property
    def is_final(self) -> bool:
        """Whether the task is over (``done``, ``failed`` or ``cancelled``)."""
        return self in (TaskState.DONE, TaskState.FAILED, TaskState.CANCELLED)

    @property
    def is_pending(self) -> bool:
        """Whether the task waits to start (``queued`` or ``scheduled``)."""
        return self in (TaskState.QUEUED, TaskState.SCHEDULED)


class ErrorCode(_StrEnum):
    """The stable error codes of replies and ``failed`` events. Compares
    equal to its string."""

    BAD_JSON = "bad_json"
    SCHEMA_VERSION = "schema_version"
    NOT_FINITE = "not_finite"
    OUTSIDE_MAP = "outside_map"
    IN_OBSTACLE = "in_obstacle"
    NOT_COVERED = "not_covered"
    UNREACHABLE = "unreachable"
    ROBOT_OFFLINE = "robot_offline"
    TOO_MANY_GOALS = "too_many_goals"
    UNKNOWN_TASK = "unknown_task"
    UNKNOWN_ROBOT = "unknown_robot"
    BAD_REQUEST = "bad_request"
    BUSY = "busy"
    INTERNAL = "internal"
    TOO_LARGE = "too_large"


Optimality = Literal["fastest", "shortest"]
"""What the single-goal tree minimises: time (``fastest``) or path length."""

StartSpec = Literal["now", "after_current"] | datetime | float
"""When a task starts: ``"now"`` (replaces the robot's current task),
``"after_current"`` (queued behind the robot's tasks), or a time: a
:class:`~datetime.datetime` (naive ones are local time) or POSIX seconds."""

Loops = int | Literal["forever"]
"""How often a patrol runs through its goals: a count ≥ 1, or ``"forever"``."""


@dataclass(frozen=True)
class ProtoError:
    """Why a task failed: a stable ``code`` and a ``message`` for people."""

    code: ErrorCode
    message: str


@dataclass(frozen=True)
class Progress:
    """How far a task has come. ``policies_to_go`` and ``time_to_go`` (s) are
    ``None`` while the task is not running."""

    goal_index: int
    loop_index: int
    policies_to_go: int | None = None
    time_to_go: float | None = None


@dataclass(frozen=True)
class TaskTimes:
    """When things happened to a task, in POSIX seconds on navd's clock:
    ``start_at`` only for a task scheduled with ``at``, ``started`` once it
    first ran, ``ended`` once it is done, failed or cancelled."""

    accepted: float
    start_at: float | None = None
    started: float | None = None
    ended: float | None = None


@dataclass(frozen=True)
class TaskStatus:
    """Where a task stands; ``error`` is set only when it ``failed``."""

    task: str
    robot: str
    state: TaskState
    progress: Progress
    times: TaskTimes
    error: ProtoError | None = None


@dataclass(frozen=True)
class MovingGoal:
    """A patrol goal: a place (m) to pass through at a velocity (m/s)."""

    x: float
    y: float
    vx: float
    vy: float


# ---------------------------------------------------------------- requests


def encode(request: dict[str, Any]) -> bytes:
    """The request as the UTF-8 JSON navd reads, ``schema`` first."""
    return json.dumps({"schema": SCHEMA_VERSION, **request}, allow_nan=False).encode()


def check_id(what: str, value: str) -> str:
    """``value`` if it is a valid robot or task id (1 to 64 of ``A-Za-z0-9_-``)."""
    if not isinstance(value, str) or not _ID.match(value):
        raise ValueError(f"{what} id must be 1 to 64 characters from A-Z a-z 0-9 _ -, got {value!r}")
    return value


def _number(what: str, value: float) -> float:
    """``value`` as a JSON number; JSON has no NaN or infinity."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{what} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite (JSON has no NaN or infinity), got {value!r}")
    return float(value)


def _start(start: StartSpec) -> str | dict[str, float]:
    if isinstance(start, str):
        if start not in ("now", "after_current"):
            raise ValueError(f'start must be "now", "after_current" or a time, got {start!r}')
        return start
    if isinstance(start, datetime):
        return {"at": start.timestamp()}
    return {"at": _number("start time", start)}


def _optimality(optimality: str) -> str:
    if optimality not in ("fastest", "shortest"):
        raise ValueError(f'optimality must be "fastest" or "shortest", got {optimality!r}')
    return optimality


def _loops(loops: Loops) -> int | str:
    if loops == "forever":
        return "forever"
    if isinstance(loops, bool) or not isinstance(loops, int) or not 1 <= loops <= _LOOPS_MAX:
        raise ValueError(f'loops must be an integer from 1 to {_LOOPS_MAX} or "forever", got {loops!r}')
    return loops


def _moving_goal(goal: MovingGoal | tuple[float, float, float, float]) -> dict[str, float]:
    if not isinstance(goal, MovingGoal):
        if len(goal) != 4:
            raise ValueError(f"a patrol goal is (x, y, vx, vy), got {goal!r}")
        goal = MovingGoal(*goal)
    return {name: _number(f"patrol goal {name}", getattr(goal, name)) for name in ("x", "y", "vx", "vy")}


def submit_request(robot: str, goal: dict[str, Any], optimality: str, start: StartSpec) -> dict[str, Any]:
    """A ``task_submit`` request for ``goal`` (see the ``*_goal`` functions)."""
    return {
        "robot": check_id("robot", robot),
        "goal": goal,
        "optimality": _optimality(optimality),
        "start": _start(start),
    }


def point_goal(x: float, y: float) -> dict[str, Any]:
    """A point goal: come to rest at (x, y) in the map frame (m)."""
    return {"kind": "point", "x": _number("x", x), "y": _number("y", y)}


def patrol_goal(goals: Iterable[MovingGoal | tuple[float, float, float, float]], loops: Loops) -> dict[str, Any]:
    """A patrol: pass through ``goals`` in order, ``loops`` times."""
    return {"kind": "patrol", "goals": [_moving_goal(g) for g in goals], "loops": _loops(loops)}


def status_request(task: str | None, robot: str | None) -> dict[str, Any]:
    """A ``task_status`` request, filtered by task and/or robot."""
    request: dict[str, Any] = {}
    if task is not None:
        request["task"] = check_id("task", task)
    if robot is not None:
        request["robot"] = check_id("robot", robot)
    return request


# ------------------------------------------------------------------ decoding


def _get(obj: dict[str, Any], name: str, kind: type | tuple[type, ...], what: str) -> Any:
    value = obj.get(name)
    if isinstance(value, bool) or not isinstance(value, kind):
        raise ProtocolError(f"{what}: field {name!r} is missing or of the wrong type: {value!r}")
    return value


_E = TypeVar("_E", bound=Enum)


def _enum(enum: type[_E], value: Any, what: str) -> _E:
    try:
        return enum(value)
    except ValueError:
        raise ProtocolError(f"{what}: unknown {enum.__name__} {value!r}") from None


def _optional(obj: dict[str, Any], name: str, kind: type | tuple[type, ...], what: str) -> Any:
    return None if obj.get(name) is None else _get(obj, name, kind, what)


def parse_json(payload: bytes, what: str) -> dict[str, Any]:
    """A payload as a JSON object of this protocol version."""
    try:
        obj = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ProtocolError(f"{what} is not JSON: {e}") from None
    if not isinstance(obj, dict):
        raise ProtocolError(f"{what} is not a JSON object")
    if obj.get("schema") != SCHEMA_VERSION:
        raise ProtocolError(
            f"{what} speaks protocol version {obj.get('schema')!r}, this client {SCHEMA_VERSION}: "
            "upgrade whichever is older"
        )
    return obj


def reply_result(payload: bytes, what: str) -> Any:
    """The ``ok`` of a reply envelope; its ``error`` raises :class:`NavdError`."""
    obj = parse_json(payload, what)
    if "error" in obj:
        error = _get(obj, "error", dict, what)
        code = _get(error, "code", str, what)
        known = code in ErrorCode._value2member_map_
        raise NavdError(ErrorCode(code) if known else code, _get(error, "message", str, what))
    if "ok" not in obj:
        raise ProtocolError(f"{what} has neither 'ok' nor 'error'")
    return obj["ok"]


def proto_error(obj: dict[str, Any], what: str) -> ProtoError:
    """A ``{"code", "message"}`` object."""
    return ProtoError(_enum(ErrorCode, _get(obj, "code", str, what), what), _get(obj, "message", str, what))


def task_status(obj: Any, what: str = "task status") -> TaskStatus:
    """A ``TaskStatus`` object."""
    if not isinstance(obj, dict):
        raise ProtocolError(f"{what} is not an object")
    progress = _get(obj, "progress", dict, what)
    times = _get(obj, "times", dict, what)
    error = _optional(obj, "error", dict, what)
    return TaskStatus(
        task=_get(obj, "task", str, what),
        robot=_get(obj, "robot", str, what),
        state=_enum(TaskState, _get(obj, "state", str, what), what),
        progress=Progress(
            goal_index=_get(progress, "goal_index", int, what),
            loop_index=_get(progress, "loop_index", int, what),
            policies_to_go=_optional(progress, "policies_to_go", int, what),
            time_to_go=_optional(progress, "time_to_go", (int, float), what),
        ),
        times=TaskTimes(
            accepted=_get(times, "accepted", (int, float), what),
            start_at=_optional(times, "start_at", (int, float), what),
            started=_optional(times, "started", (int, float), what),
            ended=_optional(times, "ended", (int, float), what),
        ),
        error=None if error is None else proto_error(error, what),
    )


def task_list(obj: Any, what: str = "task list") -> list[TaskStatus]:
    """A ``TaskList`` object: its statuses, oldest first."""
    if not isinstance(obj, dict):
        raise ProtocolError(f"{what} is not an object")
    return [task_status(t, what) for t in _get(obj, "tasks", list, what)]


# -------------------------------------------------------------------- events


def _position(value: Any) -> tuple[float, float, float, float]:
    if not isinstance(value, list) or len(value) != 4 or not all(isinstance(v, (int, float)) for v in value):
        raise ProtocolError(f"a position state is [x, y, vx, vy], got {value!r}")
    return (float(value[0]), float(value[1]), float(value[2]), float(value[3]))


def _float(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(f"expected a number, got {value!r}")
    return float(value)


def _int(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProtocolError(f"expected an integer, got {value!r}")
    return value


def _str(value: Any) -> str:
    if not isinstance(value, str):
        raise ProtocolError(f"expected a string, got {value!r}")
    return value


def _names(value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ProtocolError(f"expected a list of strings, got {value!r}")
    return tuple(value)


def _task_state(value: Any) -> TaskState:
    return _enum(TaskState, value, "event")


def _error_code(value: Any) -> ErrorCode:
    return _enum(ErrorCode, value, "event")


# How each kind-specific field decodes, by its name in the protocol.
_FIELD_DECODERS: dict[str, Callable[[Any], Any]] = {
    "switch": _int,
    "policy": _str,
    "policies_to_go": _int,
    "time_to_go": _float,
    "goal_index": _int,
    "loop_index": _int,
    "reason": _str,
    "message": _str,
    "code": _error_code,
    "obstacles": _names,
}


@dataclass(frozen=True)
class Event:
    """Something that happened to a robot's task; one subclass per ``kind``.
    ``time`` is navd's clock, POSIX seconds."""

    kind: ClassVar[str]
    robot: str
    task: str
    time: float


@dataclass(frozen=True)
class Accepted(Event):
    """navd took the task; ``state`` is ``running``, ``queued`` or ``scheduled``."""

    kind: ClassVar[str] = "accepted"
    state: TaskState


@dataclass(frozen=True)
class Started(Event):
    """The task began running."""

    kind: ClassVar[str] = "started"


@dataclass(frozen=True)
class Switch(Event):
    """A new policy went out along the tree."""

    kind: ClassVar[str] = "switch"
    switch: int
    policy: str
    policies_to_go: int
    time_to_go: float


@dataclass(frozen=True)
class GoalReached(Event):
    """A goal was reached (index 0 for a point goal)."""

    kind: ClassVar[str] = "goal_reached"
    goal_index: int
    loop_index: int


@dataclass(frozen=True)
class LoopDone(Event):
    """A patrol finished pass ``loop_index``."""

    kind: ClassVar[str] = "loop_done"
    loop_index: int


@dataclass(frozen=True)
class DomainExit(Event):
    """The state ``[x, y, ẋ, ẏ]`` left the running policy's outer funnel."""

    kind: ClassVar[str] = "domain_exit"
    switch: int
    state: tuple[float, float, float, float]


@dataclass(frozen=True)
class Recaptured(Event):
    """After an exit, a policy whose start domain holds the state took over."""

    kind: ClassVar[str] = "recaptured"
    switch: int
    policy: str
    time_to_go: float


@dataclass(frozen=True)
class Balancing(Event):
    """No start domain holds the state ``[x, y, ẋ, ẏ]``: balancing in place."""

    kind: ClassVar[str] = "balancing"
    state: tuple[float, float, float, float]


@dataclass(frozen=True)
class Rerouted(Event):
    """Obstacles changed the tree: a new switch goes around them (or goes on
    once a way they blocked reopened). ``obstacles`` names the obstacles
    involved as ``"{source}/{id}"``, at most 16."""

    kind: ClassVar[str] = "rerouted"
    switch: int
    policy: str
    time_to_go: float
    obstacles: tuple[str, ...]


@dataclass(frozen=True)
class Blocked(Event):
    """Obstacles block every way to the goal: the robot is brought to rest
    and waits; navd re-routes it by itself (:class:`Rerouted`) when a way
    opens. ``obstacles`` names them as ``"{source}/{id}"``, at most 16."""

    kind: ClassVar[str] = "blocked"
    obstacles: tuple[str, ...]


@dataclass(frozen=True)
class Paused(Event):
    """navd suspended the task."""

    kind: ClassVar[str] = "paused"
    reason: str


@dataclass(frozen=True)
class Resumed(Event):
    """The task runs again."""

    kind: ClassVar[str] = "resumed"


@dataclass(frozen=True)
class Done(Event):
    """Every goal reached."""

    kind: ClassVar[str] = "done"


@dataclass(frozen=True)
class Failed(Event):
    """The task was given up, for ``code``."""

    kind: ClassVar[str] = "failed"
    code: ErrorCode
    message: str


@dataclass(frozen=True)
class Cancelled(Event):
    """Cancelled, or replaced by a task started ``now``."""

    kind: ClassVar[str] = "cancelled"


EVENT_TYPES: dict[str, type[Event]] = {
    cls.kind: cls
    for cls in (
        Accepted,
        Started,
        Switch,
        GoalReached,
        LoopDone,
        DomainExit,
        Recaptured,
        Balancing,
        Rerouted,
        Blocked,
        Paused,
        Resumed,
        Done,
        Failed,
        Cancelled,
    )
}

# The events after which a task's state is another one.
STATE_CHANGES = frozenset({"accepted", "started", "paused", "resumed", "done", "failed", "cancelled"})


def event(payload: bytes) -> Event:
    """An ``event`` payload as its :class:`Event` subclass."""
    obj = parse_json(payload, "event")
    kind = _get(obj, "kind", str, "event")
    cls = EVENT_TYPES.get(kind)
    if cls is None:
        raise ProtocolError(f"unknown event kind {kind!r}")
    values: dict[str, Any] = {
        "robot": _get(obj, "robot", str, "event"),
        "task": _get(obj, "task", str, "event"),
        "time": _float(obj.get("time")),
    }
    for f in fields(cls)[3:]:
        if f.name not in obj:
            raise ProtocolError(f"{kind} event without {f.name!r}")
        decode: Callable[[Any], Any]
        if f.name == "state":
            decode = _task_state if cls is Accepted else _position
        else:
            decode = _FIELD_DECODERS[f.name]
        values[f.name] = decode(obj[f.name])
    return cls(**values)
