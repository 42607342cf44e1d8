"""gracenav: a Python client for navd, gracenav's navigation service.

navd serves tasks to ballbot robots over Zenoh; this package speaks its
documented protocol (proto/README.md in the gracenav repository)::

    from gracenav import Client

    with Client(connect=["tcp/127.0.0.1:7447"]) as navd:
        navd.wait_for_navd(5)
        task = navd.submit_point("bb1", 2.0, 2.0)
        print(navd.wait_for(task.task, "done", timeout=60))
"""

from .client import Client, Mode
from .errors import (
    GracenavError,
    NavdError,
    NavdTimeout,
    NavdUnreachable,
    ProtocolError,
    TaskEnded,
    TaskTimeout,
)
from .events import EventStream, EventWatch
from .messages import (
    SCHEMA_VERSION,
    Accepted,
    Balancing,
    Blocked,
    Cancelled,
    DomainExit,
    Done,
    ErrorCode,
    Event,
    Failed,
    GoalReached,
    LoopDone,
    Loops,
    MovingGoal,
    Optimality,
    Paused,
    Progress,
    TaskTimes,
    ProtoError,
    Recaptured,
    Rerouted,
    Resumed,
    Started,
    StartSpec,
    Switch,
    TaskState,
    TaskStatus,
)

__all__ = [
    "SCHEMA_VERSION",
    "Accepted",
    "Balancing",
    "Blocked",
    "Cancelled",
    "Client",
    "DomainExit",
    "Done",
    "ErrorCode",
    "Event",
    "EventStream",
    "EventWatch",
    "Failed",
    "GoalReached",
    "GracenavError",
    "LoopDone",
    "Loops",
    "Mode",
    "MovingGoal",
    "NavdError",
    "NavdTimeout",
    "NavdUnreachable",
    "Optimality",
    "Paused",
    "Progress",
    "TaskTimes",
    "ProtoError",
    "ProtocolError",
    "Recaptured",
    "Rerouted",
    "Resumed",
    "StartSpec",
    "Started",
    "Switch",
    "TaskEnded",
    "TaskState",
    "TaskStatus",
    "TaskTimeout",
]
