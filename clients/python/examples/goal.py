#!/usr/bin/env python3
"""Drive a robot to a point goal and print its events until the task ends.

Start navd and a (simulated) robot first, e.g. from the repository root:

    cargo run --release -- serve --map maps/lab.yaml &
    cargo run --release --bin simbot -- --robot bb1 --start 0.5,1.0 &
    python clients/python/examples/goal.py 2.0 2.0 --robot bb1

Ctrl-C cancels the task. Exits 0 when the robot got there, 1 otherwise.
"""

from __future__ import annotations

import sys

from gracenav import GracenavError, cli


def main() -> int:
    p = cli.parser(__doc__)
    p.add_argument("x", type=float, help="goal x in the map frame (m)")
    p.add_argument("y", type=float, help="goal y in the map frame (m)")
    p.add_argument("--optimality", choices=("fastest", "shortest"), default="fastest")
    args = p.parse_args()
    try:
        with cli.client(args) as navd, navd.events(args.robot) as events:
            task = navd.submit_point(args.robot, args.x, args.y, optimality=args.optimality)
            print("submitted:", cli.describe_status(task), flush=True)
            return 0 if cli.follow(navd, events, [task.task]) else 1
    except GracenavError as e:
        print(f"goal.py: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
