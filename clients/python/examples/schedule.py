#!/usr/bin/env python3
"""Start a point goal now, queue a second behind it and schedule a third for
later; list the tasks waiting to start, then print events until all ended.

With navd and a robot running (see goal.py), from the repository root:

    python clients/python/examples/schedule.py --robot bb1 \\
        --first 2.0,2.0 --then 0.5,1.0 --later 2.0,2.0 --in 40

`--then` starts when the robot's current task ends (`start: after_current`,
state `queued` until then). `--later` is `scheduled` until --in seconds from
now, then starts as `now` does: it replaces whatever the robot runs then.
Ctrl-C cancels the tasks that have not ended.
"""

from __future__ import annotations

import argparse
import sys
import time

from gracenav import GracenavError, cli


def point(text: str) -> tuple[float, float]:
    """X,Y as a pair of floats."""
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y, got {text!r}") from None
    return x, y


def main() -> int:
    p = cli.parser(__doc__)
    p.add_argument("--first", type=point, default=(2.0, 2.0), metavar="X,Y", help="started now (default 2,2)")
    p.add_argument("--then", type=point, default=(0.5, 1.0), metavar="X,Y", help="queued after it (default 0.5,1)")
    p.add_argument("--later", type=point, default=(2.0, 2.0), metavar="X,Y", help="scheduled (default 2,2)")
    p.add_argument("--in", dest="delay", type=float, default=40.0, help="start --later in S s (default %(default)s)")
    args = p.parse_args()
    try:
        with cli.client(args) as navd, navd.events(args.robot) as events:
            tasks = [
                navd.submit_point(args.robot, *args.first),
                navd.submit_point(args.robot, *args.then, start="after_current"),
                navd.submit_point(args.robot, *args.later, at=time.time() + args.delay),
            ]
            print("waiting to start:")
            for status in navd.status(robot=args.robot):
                if status.state.is_pending:
                    print("  " + cli.describe_status(status))
            return 0 if cli.follow(navd, events, [t.task for t in tasks]) else 1
    except GracenavError as e:
        print(f"schedule.py: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
