"""The client against a real navd with no robot: queries, error replies,
timeouts, and the checks made before anything is sent."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable

import pytest
import zenoh
from conftest import LAB_MAP, Navd, Process, Sockets, binary

from gracenav import Client, ErrorCode, NavdError, NavdTimeout, NavdUnreachable


def test_a_fresh_navd_knows_no_tasks(navd: Navd) -> None:
    with navd.client() as c:
        assert c.status() == []


def test_error_replies_raise_navd_error_with_the_stable_code(navd: Navd) -> None:
    with navd.client() as c:
        with pytest.raises(NavdError) as submit:
            c.submit_point("ghost", 2.0, 2.0)
        with pytest.raises(NavdError) as cancel:
            c.cancel("t99")
        with pytest.raises(NavdError) as by_task:
            c.status(task="t99")
        with pytest.raises(NavdError) as by_robot:
            c.status(robot="ghost")
        assert c.status() == [], "refused requests leave no task behind"
    assert submit.value.code == ErrorCode.UNKNOWN_ROBOT
    assert cancel.value.code == "unknown_task"
    assert by_task.value.code == ErrorCode.UNKNOWN_TASK
    assert by_robot.value.code == ErrorCode.UNKNOWN_ROBOT
    assert "t99" in cancel.value.message
    assert str(cancel.value).startswith("unknown_task: ")


def test_a_client_mode_session_talks_to_navd_directly(navd: Navd) -> None:
    with navd.client(mode="client") as c:
        assert c.status() == []


def test_no_navd_is_a_timeout_that_says_what_to_check(prefix: str, sockets: Sockets) -> None:
    endpoint = sockets.endpoint("nobody")
    with Client(prefix=prefix, connect=[endpoint], timeout=0.5) as c:
        started = time.monotonic()
        with pytest.raises(NavdTimeout) as e:
            c.status()
        elapsed = time.monotonic() - started
        with pytest.raises(NavdTimeout):
            c.wait_for_navd(0.2)
    assert 0.4 < elapsed < 2.0
    assert isinstance(e.value, TimeoutError)
    message = str(e.value)
    assert "navd runs" in message and endpoint in message and prefix in message


def test_a_peers_wildcard_token_is_not_navd(prefix: str, sockets: Sockets) -> None:
    # A peer's token on every key under the prefix matches the client's
    # subscription to navd's key; only navd's exact key may count.
    endpoint = sockets.endpoint("impostor")
    config = zenoh.Config()
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    impostor = zenoh.open(config)
    try:
        token = impostor.liveliness().declare_token(f"{prefix}/**")
        with Client(prefix=prefix, connect=[endpoint], timeout=0.5) as c:
            with pytest.raises(NavdTimeout):
                c.wait_for_navd(1.0)
        token.undeclare()
    finally:
        impostor.close()


def test_another_prefix_is_a_timeout_too(navd: Navd) -> None:
    with Client(prefix=f"{navd.prefix}-other", connect=[navd.endpoint], timeout=0.5) as c:
        with pytest.raises(NavdTimeout, match="prefix"):
            c.status()


def test_client_mode_with_nothing_listening_fails_at_once(prefix: str, sockets: Sockets) -> None:
    endpoint = sockets.endpoint("nobody")
    started = time.monotonic()
    with pytest.raises(NavdUnreachable, match="client mode") as e:
        Client(prefix=prefix, connect=[endpoint], mode="client")
    assert time.monotonic() - started < 2.0
    assert endpoint in str(e.value)


def test_navd_stopping_is_noticed_through_its_liveliness_token(navd: Navd) -> None:
    with navd.client(timeout=0.5) as c:
        assert c.status() == []
        navd.process.stop()
        with pytest.raises(NavdTimeout):
            c.status()


def test_a_navd_started_after_the_client_is_found(prefix: str, sockets: Sockets) -> None:
    endpoint = sockets.endpoint("navd")
    with Client(prefix=prefix, connect=[endpoint], timeout=10.0) as c:
        process = Process(
            "navd", [str(binary("navd")), "serve", "--prefix", prefix, "--map", str(LAB_MAP), "--listen", endpoint]
        )
        try:
            c.wait_for_navd()
            assert c.status() == []
        finally:
            process.cleanup()


def test_what_the_schema_forbids_is_refused_before_sending(prefix: str, sockets: Sockets) -> None:
    # No navd: anything that reached the network would end in NavdTimeout instead.
    calls: list[tuple[type[Exception], Callable[[Client], object]]] = [
        (ValueError, lambda c: c.submit_point("bb 1", 1.0, 1.0)),
        (ValueError, lambda c: c.submit_point("b" * 65, 1.0, 1.0)),
        (ValueError, lambda c: c.submit_point("bb1", math.nan, 1.0)),
        (TypeError, lambda c: c.submit_point("bb1", "1.0", 1.0)),  # type: ignore[arg-type]
        (ValueError, lambda c: c.submit_point("bb1", 1.0, 1.0, optimality="quickest")),  # type: ignore[arg-type]
        (ValueError, lambda c: c.submit_point("bb1", 1.0, 1.0, start="later")),  # type: ignore[arg-type]
        (TypeError, lambda c: c.submit_point("bb1", 1.0, 1.0, start="after_current", at=1.0)),
        (ValueError, lambda c: c.submit_patrol("bb1", [(1.0, 1.0, 0.5, 0.0)], loops=0)),
        (ValueError, lambda c: c.submit_patrol("bb1", [(1.0, 1.0, 0.5)], loops=1)),  # type: ignore[list-item]
        (ValueError, lambda c: c.cancel("t/1")),
        (ValueError, lambda c: c.status(robot="*")),
        (ValueError, lambda c: c.events(robot="a/b")),
    ]
    with Client(prefix=prefix, connect=[sockets.endpoint("nobody")], timeout=0.2) as c:
        for error, call in calls:
            with pytest.raises(error):
                call(c)


def test_a_prefix_with_wildcards_is_refused() -> None:
    for bad in ("", "a/*", "a//b", "/gracenav", "site$"):
        with pytest.raises(ValueError):
            Client(prefix=bad)


def test_closing_the_client_ends_a_blocked_event_iteration(navd: Navd) -> None:
    c = navd.client()
    stream = c.events()
    received: list[object] = []
    reader = threading.Thread(target=lambda: received.extend(stream))
    reader.start()
    c.close()
    reader.join(timeout=2)
    assert not reader.is_alive() and received == []
