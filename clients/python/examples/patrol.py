#!/usr/bin/env python3
"""Send a robot on a patrol through moving goals and print its events.

Start navd and a (simulated) robot first, e.g. from the repository root:

    cargo run --release -- serve --map maps/lab_patrol.yaml &
    cargo run --release --bin simbot -- --robot bb1 --start 0.75,0.75 &
    python clients/python/examples/patrol.py --robot bb1 --loops 2 \\
        --goal 2.25,0.75,0.5,0 --goal 2.75,2.25,0,0.5 \\
        --goal 1.25,2.75,-0.5,0 --goal 0.75,1.25,0,-0.5

Each --goal is X,Y,VX,VY: a place (m) to pass through at a velocity (m/s);
navd refuses goals no policy can pass through (`not_covered`, `unreachable`).
--forever patrols until Ctrl-C, which cancels the task.
"""

from __future__ import annotations

import argparse
import sys

from gracenav import GracenavError, MovingGoal, cli


def moving_goal(text: str) -> MovingGoal:
    """X,Y,VX,VY as a :class:`MovingGoal`."""
    try:
        x, y, vx, vy = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y,VX,VY, got {text!r}") from None
    return MovingGoal(x, y, vx, vy)


def main() -> int:
    p = cli.parser(__doc__)
    p.add_argument("--goal", dest="goals", type=moving_goal, action="append", required=True, metavar="X,Y,VX,VY")
    loops = p.add_mutually_exclusive_group()
    loops.add_argument("--loops", type=int, default=1, help="passes through the goals (default %(default)s)")
    loops.add_argument("--forever", action="store_true", help="patrol until cancelled")
    p.add_argument("--optimality", choices=("fastest", "shortest"), default="fastest")
    args = p.parse_args()
    try:
        with cli.client(args) as navd, navd.events(args.robot) as events:
            task = navd.submit_patrol(
                args.robot, args.goals, loops="forever" if args.forever else args.loops, optimality=args.optimality
            )
            print("submitted:", cli.describe_status(task), flush=True)
            return 0 if cli.follow(navd, events, [task.task]) else 1
    except GracenavError as e:
        print(f"patrol.py: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
