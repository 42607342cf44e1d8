"""The client against a real navd and the real simulated robot, simbot."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from datetime import datetime, timedelta

import pytest
from conftest import Navd, Process

from gracenav import (
    Accepted,
    Cancelled,
    Done,
    ErrorCode,
    Event,
    EventStream,
    GoalReached,
    LoopDone,
    MovingGoal,
    NavdError,
    Started,
    Switch,
    TaskState,
)

ROBOT = "bb1"
START = (0.5, 1.0)
GOAL = (2.0, 2.0)


def events_until(stream: EventStream, task: str, last: type[Event], timeout: float = 5.0) -> list[Event]:
    """The stream's events in order, up to and including ``task``'s first ``last``."""
    seen: list[Event] = []
    while not seen or not (seen[-1].task == task and isinstance(seen[-1], last)):
        ev = stream.get(timeout=timeout)
        assert ev is not None, f"no {last.kind} event within {timeout} s; seen {[e.kind for e in seen]}"
        seen.append(ev)
    return seen


def test_bad_goals_get_their_error_codes(navd: Navd, simbot: Callable[..., Process]) -> None:
    simbot(ROBOT, *START)
    with navd.client() as c:
        errors = {}
        for what, goal in {"outside": (5.0, 1.0), "obstacle": (1.25, 2.25)}.items():
            try:
                c.submit_point(ROBOT, *goal)
            except NavdError as e:
                errors[what] = e.code
        assert c.status(robot=ROBOT) == [], "a refused goal makes no task"
    assert errors == {"outside": ErrorCode.OUTSIDE_MAP, "obstacle": ErrorCode.IN_OBSTACLE}


def test_the_robot_reaches_a_point_goal(navd: Navd, simbot: Callable[..., Process]) -> None:
    robot = simbot(ROBOT, *START)
    with navd.client() as c, c.events(ROBOT) as stream:
        submitted = c.submit_point(ROBOT, *GOAL)
        assert (submitted.robot, submitted.state) == (ROBOT, TaskState.RUNNING)
        final = c.wait_for(submitted.task, "done", timeout=40)
        events = events_until(stream, submitted.task, Done)
        listed = c.status()
    robot.stop()
    summary = json.loads(robot.output().splitlines()[-1])

    assert final.state == TaskState.DONE and final.progress.policies_to_go is None
    assert [t.task for t in listed] == [submitted.task] and listed[0].state == "done"
    kinds = [e.kind for e in events]
    assert isinstance(events[0], Accepted) and events[0].state == TaskState.RUNNING, kinds
    assert any(isinstance(e, Started) for e in events), kinds
    switches = [e for e in events if isinstance(e, Switch)]
    assert len(switches) >= 2, kinds
    assert switches[-1].policies_to_go <= switches[0].policies_to_go
    assert [e for e in events if isinstance(e, GoalReached)][-1].goal_index == 0
    assert not {"domain_exit", "balancing", "failed"} & set(kinds), kinds
    x, y = summary["state"][:2]
    assert math.hypot(x - GOAL[0], y - GOAL[1]) <= 0.05, summary


def test_cancelling_a_running_task_stops_it(navd: Navd, simbot: Callable[..., Process]) -> None:
    simbot(ROBOT, *START)
    seen: list[Event] = []
    cancelled = threading.Event()

    def on_event(ev: Event) -> None:
        seen.append(ev)
        if isinstance(ev, Cancelled):
            cancelled.set()

    with navd.client() as c, c.on_event(on_event):
        task = c.submit_point(ROBOT, *GOAL).task
        running = c.wait_for(task, "running", timeout=5)
        after = c.cancel(task)
        again = c.cancel(task)
        assert cancelled.wait(5), [e.kind for e in seen]
    assert running.state == TaskState.RUNNING
    assert after.state == TaskState.CANCELLED and again == after
    assert seen[0].kind == "accepted" and all(e.robot == ROBOT and e.task == task for e in seen)


# The paper's surveillance loop on maps/lab_patrol.yaml, as navd's own tests run it.
PATROL = [(2.25, 0.75, 0.5, 0.0), (2.75, 2.25, 0.0, 0.5), (1.25, 2.75, -0.5, 0.0), (0.75, 1.25, 0.0, -0.5)]


@pytest.mark.map("lab_patrol.yaml")
def test_a_patrol_passes_its_goals_in_order(navd: Navd, simbot: Callable[..., Process]) -> None:
    simbot(ROBOT, 0.75, 0.75)
    with navd.client() as c, c.events(ROBOT) as stream:
        submitted = c.submit_patrol(ROBOT, [MovingGoal(*g) for g in PATROL], loops=1)
        final = c.wait_for(submitted.task, "done", timeout=60)
        events = events_until(stream, submitted.task, Done)
    reached = [(e.goal_index, e.loop_index) for e in events if isinstance(e, GoalReached)]
    assert reached == [(0, 0), (1, 0), (2, 0), (3, 0)], [e.kind for e in events]
    assert [e.loop_index for e in events if isinstance(e, LoopDone)] == [0]
    assert final.state == TaskState.DONE


def test_queued_and_scheduled_tasks_wait_their_turn(navd: Navd, simbot: Callable[..., Process]) -> None:
    simbot(ROBOT, *START)
    here = START  # a goal where the robot stands: done as soon as it is held there
    with navd.client() as c, c.events(ROBOT) as stream:
        # A real move first, so that the queued task still waits when asked.
        first = c.submit_point(ROBOT, *GOAL)
        queued = c.submit_point(ROBOT, *here, start="after_current")
        at = time.time() + 3600
        later = c.submit_point(ROBOT, *GOAL, at=at)
        pending = [(t.task, t.state, t.times.start_at) for t in c.status(robot=ROBOT) if t.state.is_pending]
        assert c.cancel(later.task).state == TaskState.CANCELLED
        c.wait_for(queued.task, "done", timeout=40)
        soon = c.submit_point(ROBOT, *here, at=datetime.now() + timedelta(seconds=1))
        c.wait_for(soon.task, "done", timeout=20)
        finals = {t.task: t.state for t in c.status(robot=ROBOT)}
        events = events_until(stream, soon.task, Done)
    assert [first.state, queued.state, later.state, soon.state] == ["running", "queued", "scheduled", "scheduled"]
    assert pending == [(queued.task, "queued", None), (later.task, "scheduled", at)]
    assert finals == {first.task: "done", queued.task: "done", later.task: "cancelled", soon.task: "done"}
    order = [(e.task, e.kind) for e in events if e.kind in ("started", "done")]
    assert order == [
        (first.task, "started"),
        (first.task, "done"),
        (queued.task, "started"),
        (queued.task, "done"),
        (soon.task, "started"),
        (soon.task, "done"),
    ], order
    accepted = [e for e in events if isinstance(e, Accepted)]
    assert [a.state for a in accepted] == ["running", "queued", "scheduled", "scheduled"]
