"""Fixtures: a real ``navd serve`` per test, and the real ``simbot``.

Binaries come from ``$GRACENAV_BIN_DIR`` (``scripts/python-tests.sh`` builds
them with ``cargo build --profile test --workspace --all-targets`` and sets it
to ``$CARGO_TARGET_DIR/debug``), else ``$CARGO_TARGET_DIR/debug``, else
``/var/tmp/gracenav-target/debug``.

Endpoints: every test has a directory of Unix sockets of its own
(:class:`Sockets`, under ``/tmp``: a socket's path must fit in about 108
bytes), as the Rust tests do, so tests and concurrent runs never meet and no
port is handed out. Every test has its own key prefix too.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from gracenav import Client, NavdError, NavdTimeout

REPO = Path(__file__).resolve().parents[3]
LAB_MAP = REPO / "maps" / "lab.yaml"
BIN_DIR = Path(
    os.environ.get("GRACENAV_BIN_DIR") or Path(os.environ.get("CARGO_TARGET_DIR", "/var/tmp/gracenav-target")) / "debug"
)

# navd loads its palette and library in well under a second, but builds the
# palette first when its cache is missing or stale (a few seconds).
NAVD_READY_TIMEOUT = 30.0


class Sockets:
    """A test's directory of Unix sockets; :meth:`cleanup` removes it."""

    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="gracenav-py-", dir="/tmp"))

    def endpoint(self, name: str) -> str:
        """``unixsock-stream/{dir}/{name}``: a Zenoh endpoint of this test only."""
        return f"unixsock-stream/{self.dir / name}"

    def cleanup(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


@pytest.fixture
def sockets() -> Iterator[Sockets]:
    """The test's own directory of Unix sockets."""
    s = Sockets()
    yield s
    s.cleanup()


def binary(name: str) -> Path:
    """A workspace binary, which must have been built."""
    path = BIN_DIR / name
    if not path.exists():
        pytest.fail(f"{path} is missing: run scripts/python-tests.sh (it builds the binaries)", pytrace=False)
    return path


@dataclass
class Process:
    """A child process with its stdout and stderr in files of their own;
    :meth:`stop` ends it, :meth:`cleanup` removes the files."""

    name: str
    args: list[str]
    out_path: Path = field(init=False)
    log_path: Path = field(init=False)
    popen: subprocess.Popen[bytes] = field(init=False)

    def __post_init__(self) -> None:
        self.out_path = _temp(f"{self.name}-", ".out")
        self.log_path = _temp(f"{self.name}-", ".log")
        env = {**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "info,zenoh=warn")}
        with self.out_path.open("wb") as stdout, self.log_path.open("wb") as stderr:
            self.popen = subprocess.Popen(self.args, stdout=stdout, stderr=stderr, env=env)

    def log(self) -> str:
        """What the process wrote to stderr so far."""
        return self.log_path.read_text(errors="replace")

    def output(self) -> str:
        """What the process wrote to stdout so far."""
        return self.out_path.read_text(errors="replace")

    def exited(self) -> int | None:
        """Its exit code, or ``None`` while it runs."""
        return self.popen.poll()

    def stop(self) -> int:
        """SIGTERM (a clean shutdown), then SIGKILL if it lingers; its exit code."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        return self.popen.returncode

    def cleanup(self) -> None:
        """Stop it if it still runs, and remove its files."""
        self.stop()
        self.out_path.unlink(missing_ok=True)
        self.log_path.unlink(missing_ok=True)


def _temp(prefix: str, suffix: str) -> Path:
    fd, path = tempfile.mkstemp(prefix=f"gracenav-py-{prefix}", suffix=suffix)
    os.close(fd)
    return Path(path)


@dataclass
class Navd:
    """A running ``navd serve`` on its own prefix and Unix socket."""

    prefix: str
    endpoint: str
    process: Process

    def client(self, **kwargs: object) -> Client:
        """A client for this navd (peer mode unless told otherwise)."""
        return Client(prefix=self.prefix, connect=[self.endpoint], **kwargs)  # type: ignore[arg-type]

    def log(self) -> str:
        """navd's log so far, for failure messages."""
        return self.process.log()


@pytest.fixture
def prefix(request: pytest.FixtureRequest) -> str:
    """A key prefix of the test's own: run and test name."""
    name = re.sub(r"[^A-Za-z0-9_-]", "-", request.node.name)
    return f"pytest-{os.getpid()}-{name}"


@pytest.fixture
def navd(prefix: str, sockets: Sockets, request: pytest.FixtureRequest) -> Iterator[Navd]:
    """navd serving the lab map (or the one a ``@pytest.mark.map("file")``
    names, in maps/) under the test's prefix, ready for queries: its
    liveliness token is seen, and navd declares it after its queryables."""
    marker = request.node.get_closest_marker("map")
    map_file = REPO / "maps" / marker.args[0] if marker else LAB_MAP
    endpoint = sockets.endpoint("navd")
    process = Process(
        "navd",
        [str(binary("navd")), "serve", "--prefix", prefix, "--map", str(map_file), "--listen", endpoint],
    )
    server = Navd(prefix, endpoint, process)
    try:
        with server.client() as probe:
            probe.wait_for_navd(NAVD_READY_TIMEOUT)
    except NavdTimeout:
        code = process.exited()
        log = process.log()
        process.cleanup()
        state = f"exited with {code}" if code is not None else "still running"
        pytest.fail(f"navd not ready after {NAVD_READY_TIMEOUT} s ({state}); its log:\n{log}", pytrace=False)
    yield server
    process.cleanup()


@pytest.fixture
def simbot(navd: Navd) -> Iterator[Callable[..., Process]]:
    """Start the simulated ballbot ``robot`` at rest at ``(x, y)``, talking
    to ``navd``; navd knows the robot once this returns."""
    started: list[Process] = []

    def start(robot: str = "bb1", x: float = 0.5, y: float = 1.0) -> Process:
        process = Process(
            "simbot",
            [
                str(binary("simbot")),
                "--prefix",
                navd.prefix,
                "--connect",
                navd.endpoint,
                "--robot",
                robot,
                "--start",
                f"{x},{y}",
            ],
        )
        started.append(process)
        wait_robot_known(navd, robot, process)
        return process

    yield start
    for process in started:
        process.cleanup()


def wait_robot_known(navd: Navd, robot: str, process: Process, timeout: float = 10.0) -> None:
    """Wait until navd answers a status query for ``robot``: it has seen its poses."""
    deadline = time.monotonic() + timeout
    with navd.client() as c:
        while True:
            try:
                c.status(robot=robot)
                return
            except NavdError as e:
                if e.code != "unknown_robot" or time.monotonic() > deadline or process.exited() is not None:
                    pytest.fail(
                        f"navd never saw {robot}'s poses ({e}); simbot log:\n{process.log()}\nnavd log:\n{navd.log()}",
                        pytrace=False,
                    )
            time.sleep(0.05)
