#!/usr/bin/env python3
"""Print navd's live events, of one robot or of all, until Ctrl-C.

With navd running (see goal.py), from the repository root:

    python clients/python/examples/watch.py              # every robot
    python clients/python/examples/watch.py --robot bb1  # one robot
    python clients/python/examples/watch.py --status     # the task list first
"""

from __future__ import annotations

import sys

from gracenav import GracenavError, cli


def main() -> int:
    p = cli.parser(__doc__, robot=None)
    p.add_argument("--status", action="store_true", help="print the tasks navd knows first")
    args = p.parse_args()
    try:
        with cli.client(args) as navd, navd.events(args.robot) as events:
            if args.status:
                for status in navd.status(robot=args.robot):
                    print(cli.describe_status(status))
            print(f"watching {events.key_expr} (Ctrl-C stops)", flush=True)
            for ev in events:
                print(cli.describe_event(ev), flush=True)
    except GracenavError as e:
        print(f"watch.py: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
