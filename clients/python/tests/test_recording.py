"""``navd record`` beside a ``navd serve`` + ``simbot`` run, read back with
an MCAP reader that is not gracenav's: the ``mcap`` package from PyPI, each
message validated by ``jsonschema`` against its channel's schema."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import jsonschema
from conftest import Navd, Process, binary, free_port
from mcap.reader import make_reader

ROBOT = "bb1"


def test_a_recorded_run_reads_back_with_its_schemas(
    navd: Navd, simbot: Callable[..., Process], tmp_path: Path
) -> None:
    out = tmp_path / "run.mcap"
    recorder = Process(
        "record",
        [
            str(binary("navd")),
            "record",
            "--out",
            str(out),
            "--prefix",
            navd.prefix,
            "--connect",
            navd.endpoint,
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
        ],
    )
    try:
        robot = simbot(ROBOT, 0.5, 1.0)
        with navd.client() as c:
            task = c.submit_point(ROBOT, 2.0, 2.0).task
            c.wait_for(task, "done", timeout=40)
        robot.stop()
        assert recorder.stop() == 0, recorder.log()
    finally:
        log = recorder.log()
        recorder.cleanup()

    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "SIGTERM writes the summary"
        validators = {}
        last: dict[str, int] = {}
        counts: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None, f"{channel.topic} has no schema"
            assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
            if schema.id not in validators:
                doc = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(doc)
                validators[schema.id] = jsonschema.Draft202012Validator(doc)
            validators[schema.id].validate(json.loads(message.data))
            assert message.log_time >= last.get(channel.topic, 0), f"{channel.topic}: log time went back"
            last[channel.topic] = message.log_time
            counts[channel.topic] = counts.get(channel.topic, 0) + 1

    robot_key = f"{navd.prefix}/robot/{ROBOT}"
    for topic in ["pose", "switch", "events"]:
        assert counts.get(f"{robot_key}/{topic}", 0) > 0, (counts, log)
    assert counts.get(f"{navd.prefix}/map/get", 0) >= 1, (counts, log)
    assert summary.statistics is not None
    assert summary.statistics.message_count == sum(counts.values())
    assert set(counts) == {c.topic for c in summary.channels.values()}
