"""The examples as a user runs them: their own process, against a real navd
and the real simulated robot."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from conftest import Navd, Process

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_the_goal_example_drives_simbot_to_the_goal(navd: Navd, simbot: Callable[..., Process]) -> None:
    simbot("bb1", 0.5, 1.0)
    run = subprocess.run(
        [
            sys.executable,
            str(EXAMPLES / "goal.py"),
            "2.0",
            "2.0",
            "--robot",
            "bb1",
            "--prefix",
            navd.prefix,
            "--connect",
            navd.endpoint,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, f"goal.py exited {run.returncode}\n{run.stdout}\n{run.stderr}"
    lines = run.stdout.splitlines()
    assert lines[0].startswith("submitted:"), run.stdout
    assert any("goal_reached" in line for line in lines), run.stdout
    assert " done " in lines[-1], f"the last line is the task's final status: {run.stdout}"
