"""``navd record`` beside a ``navd serve`` + ``simbot`` run, read back with
an MCAP reader that is not gracenav's: the ``mcap`` package from PyPI, each
key's message validated by ``jsonschema`` against its channel's schema, and
each view message (Foxglove's own schemas) decoded with its channel's
protobuf descriptors by ``mcap-protobuf-support``."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import jsonschema
from conftest import Navd, Process, Sockets, binary
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

ROBOT = "bb1"


def test_a_recorded_run_reads_back_with_its_schemas(
    navd: Navd, simbot: Callable[..., Process], sockets: Sockets, tmp_path: Path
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
            sockets.endpoint("recorder"),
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
        protobuf = DecoderFactory()
        view: dict[str, object] = {}
        last: dict[str, int] = {}
        counts: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert schema is not None, f"{channel.topic} has no schema"
            if channel.topic.startswith(f"{navd.prefix}/view/"):
                assert (schema.encoding, channel.message_encoding) == ("protobuf", "protobuf")
                assert schema.name.startswith("foxglove."), schema.name
                decode = protobuf.decoder_for(channel.message_encoding, schema)
                assert decode is not None, f"{channel.topic}: no decoder for {schema.name}"
                view[channel.topic] = decode(message.data)
            else:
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
    grid = view[f"{navd.prefix}/view/map"]
    assert grid.column_count > 0 and len(grid.data) % grid.row_stride == 0, grid.column_count
    position = view[f"{navd.prefix}/view/robot/{ROBOT}/pose"].pose.position
    assert abs(position.x - 2.0) < 0.1 and abs(position.y - 2.0) < 0.1, "the last pose is at the goal"
    policies = view[f"{navd.prefix}/view/policies"]
    assert policies.entities and policies.entities[0].lines, "a policy's reference and funnel"
    assert summary.statistics is not None
    assert summary.statistics.message_count == sum(counts.values())
    assert set(counts) == {c.topic for c in summary.channels.values()}
