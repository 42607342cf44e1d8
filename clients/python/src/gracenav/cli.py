"""Command-line plumbing shared by the examples: the connection flags, a
:class:`~gracenav.Client` built from them, and one-line texts for events and
task statuses."""

from __future__ import annotations

import argparse
from dataclasses import fields
from datetime import datetime, timezone

from .client import DEFAULT_CONNECT, DEFAULT_PREFIX, Client
from .events import EventStream
from .messages import Event, TaskState, TaskStatus


def parser(description: str | None, robot: str | None = "bb1") -> argparse.ArgumentParser:
    """An argument parser with ``--connect``, ``--prefix``, ``--mode``,
    ``--timeout`` and ``--robot`` (default ``robot``; ``None``: every robot)."""
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--connect",
        action="append",
        metavar="EP",
        help=f"zenoh endpoint of navd or a router (repeatable; default {DEFAULT_CONNECT[0]})",
    )
    p.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix navd serves under (default %(default)s)")
    p.add_argument("--mode", choices=("peer", "client"), default="peer", help="zenoh mode (default %(default)s)")
    p.add_argument("--timeout", type=float, default=5.0, help="how long to wait for navd, s (default %(default)s)")
    p.add_argument("--robot", default=robot, help=f"robot id (default {robot or 'every robot'})")
    return p


def client(args: argparse.Namespace) -> Client:
    """The client the connection flags describe, once navd is seen alive."""
    c = Client(prefix=args.prefix, connect=args.connect or list(DEFAULT_CONNECT), mode=args.mode, timeout=args.timeout)
    try:
        c.wait_for_navd()
    except BaseException:
        c.close()
        raise
    return c


def follow(navd: Client, events: EventStream, tasks: list[str]) -> bool:
    """Print the events of ``tasks`` until every one has ended; Ctrl-C
    cancels those still going. ``True`` if all ended ``done``.

    Events are sent best effort, so the tasks' statuses are also read after
    each second without one."""
    going = set(tasks)
    try:
        while going:
            ev = events.get(timeout=1.0)
            if ev is not None and ev.task in going:
                print(describe_event(ev), flush=True)
            if ev is None or ev.kind in ("done", "failed", "cancelled"):
                going = {t for t in going if not navd.status(task=t)[0].state.is_final}
    except KeyboardInterrupt:
        for task in going:
            print("cancelled:", describe_status(navd.cancel(task)))
        return False
    finals = [navd.status(task=t)[0] for t in tasks]
    for status in finals:
        print(describe_status(status))
    return all(s.state == TaskState.DONE for s in finals)


def describe_event(ev: Event) -> str:
    """One line for people: clock time, robot, task, kind and its fields."""
    clock = datetime.fromtimestamp(ev.time).strftime("%H:%M:%S.%f")[:-3]
    extra = " ".join(f"{f.name}={_text(getattr(ev, f.name))}" for f in fields(ev)[3:])
    return f"{clock} {ev.robot} {ev.task} {ev.kind} {extra}".rstrip()


def describe_status(status: TaskStatus) -> str:
    """One line for people: task, robot, state, progress and any error."""
    p = status.progress
    text = f"{status.task} {status.robot} {status.state} goal {p.goal_index} loop {p.loop_index}"
    if status.times.start_at is not None and status.times.started is None:
        at = datetime.fromtimestamp(status.times.start_at, timezone.utc)
        text += f", starts {at:%Y-%m-%dT%H:%M:%SZ}"
    if p.time_to_go is not None:
        text += f", {p.policies_to_go} policies / {p.time_to_go:.1f} s to go"
    if status.error is not None:
        text += f" ({status.error.code}: {status.error.message})"
    return text


def _text(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.2f}"
    if isinstance(value, tuple):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    return str(value)
