#!/usr/bin/env python3
"""Checks a yardmaster recording as a stranger's tools read it (docs/recording.md).

Reads the MCAP file with the `mcap` library and fails, naming the topic and message, when:
- a channel has no schema (schema id 0), or a JSON channel's schema is not a real JSON Schema
  (no properties, e.g. `{"type":"object"}`);
- a protobuf message does not decode against its channel's FileDescriptorSet;
- a JSON message does not validate against its channel's JSON Schema (`jsonschema`);
- a JSON channel's schema uses what Foxglove's JSON Schema reader refuses ($ref, a field with no
  type, arrays of arrays), so Foxglove could not show the topic;
- a topic that Foxglove needs to show the yard is missing (the plan's scene, the locomotives,
  the fixes, the cameras' transforms and calibrations, the log, the lateral deviation).

Usage: check_recording.py FILE.mcap [--live]   (--live: a live run's recording, without cameras)
Prints one line per topic and a closing 'N passed, 0 failed'; exits 1 on the first kind of failure
found, after listing every failure.
"""

import argparse
import json
import sys

import jsonschema
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

# Topics every simulated recording with the cameras must carry; a live one lacks the cameras'.
REQUIRED = [
    "/scene/plan",
    "/scene/locos",
    "/scene/fixes/marvelmind",
    "/yard/log",
    "/lateral/marvelmind",
    "/fused/state",
]
REQUIRED_WITH_CAMERAS = [
    "/scene/fixes/camera",
    "/camera/ceiling-west/transform",
    "/camera/ceiling-west/calibration",
    "/camera/ceiling-east/transform",
    "/camera/ceiling-east/calibration",
]


def protobuf_class(schema):
    """The message class of a protobuf schema record (a serialized FileDescriptorSet)."""
    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def resolve_type(types):
    """A field's type as Foxglove's JSON Schema reader names it: "null" dropped from a union,
    integer and number one; "mixed" for any other union (the reader leaves such a field out)."""
    if not isinstance(types, list):
        return types
    kept = sorted({t for t in types if t != "null"})
    if len(kept) == 1:
        return kept[0]
    if kept == ["integer", "number"]:
        return "number"
    return "null" if not kept else "mixed"


def foxglove_problems(schema, path="$"):
    """What Foxglove's JSON Schema reader refuses in an object schema (it then shows no message of
    the topic): a `oneOf` of other than numbers, a field without a type, `$ref`, an array of
    arrays. A field of several types it leaves out, which is no problem."""
    if resolve_type(schema.get("type")) != "object":
        return [f"{path}: type {schema.get('type')!r}, not an object"]
    problems = []
    for name, field in (schema.get("properties") or {}).items():
        where = f"{path}.{name}"
        if "oneOf" in field:
            if not all(isinstance(a.get("const"), (int, float)) for a in field["oneOf"]):
                problems.append(f"{where}: oneOf of other than numbers")
            continue
        field_type = resolve_type(field.get("type"))
        item_type = resolve_type((field.get("items") or {}).get("type")) if field_type == "array" else None
        if "mixed" in (field_type, item_type):
            continue
        if field_type in ("boolean", "string", "number", "integer"):
            continue
        if field_type == "object":
            problems.extend(foxglove_problems(field, where))
        elif field_type == "array":
            if item_type == "object":
                problems.extend(foxglove_problems(field["items"], where + "[]"))
            elif item_type not in ("boolean", "string", "number", "integer"):
                problems.append(f"{where}: array of {item_type!r}")
        else:
            problems.append(f"{where}: type {field.get('type')!r}")
    return problems


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording")
    parser.add_argument("--live", action="store_true", help="a live run's recording (no cameras)")
    args = parser.parse_args()

    failures = []
    failed_messages = 0
    counts = {}
    decoders = {}
    with open(args.recording, "rb") as file:
        reader = make_reader(file)
        summary = reader.get_summary()
        if summary is None:
            print(f"{args.recording}: no summary section (the recording was not finished)")
            return 1
        for channel in summary.channels.values():
            if channel.schema_id == 0:
                failures.append(f"{channel.topic}: schema id 0 (no schema)")
                continue
            schema = summary.schemas[channel.schema_id]
            if channel.message_encoding == "protobuf":
                if schema.encoding != "protobuf":
                    failures.append(f"{channel.topic}: protobuf messages with a {schema.encoding!r} schema")
                    continue
                decoders[channel.id] = ("protobuf", protobuf_class(schema))
            elif channel.message_encoding == "json":
                if schema.encoding != "jsonschema":
                    failures.append(f"{channel.topic}: JSON messages with a {schema.encoding!r} schema")
                    continue
                schema_json = json.loads(schema.data)
                if not schema_json.get("properties"):
                    failures.append(f"{channel.topic}: schema {schema.name} names no properties: {schema.data[:80]!r}")
                jsonschema.validators.validator_for(schema_json).check_schema(schema_json)
                for problem in foxglove_problems(schema_json):
                    failures.append(f"{channel.topic}: Foxglove cannot read schema {schema.name}: {problem}")
                validator = jsonschema.validators.validator_for(schema_json)(schema_json)
                decoders[channel.id] = ("json", validator)
            else:
                failures.append(f"{channel.topic}: unexpected message encoding {channel.message_encoding!r}")

        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            decoder = decoders.get(channel.id)
            if decoder is None:
                continue
            kind, check = decoder
            where = f"{channel.topic} message {message.sequence} at {message.log_time} ns"
            if kind == "protobuf":
                try:
                    decoded = check.FromString(message.data)
                except Exception as error:  # the protobuf library raises DecodeError and others
                    failed_messages += 1
                    failures.append(f"{where}: does not decode as {schema.name}: {error}")
                    continue
                # Fields the schema does not know would decode silently as unknown fields: the
                # message must say the same when encoded again from what was decoded.
                if decoded.SerializeToString(deterministic=True) != message.data:
                    failed_messages += 1
                    failures.append(f"{where}: encodes back differently as {schema.name}")
            else:
                try:
                    value = json.loads(message.data)
                except ValueError as error:
                    failed_messages += 1
                    failures.append(f"{where}: not JSON: {error}")
                    continue
                errors = sorted(check.iter_errors(value), key=lambda e: list(e.path))
                failed_messages += 1 if errors else 0
                for error in errors[:3]:
                    failures.append(f"{where}: {'/'.join(map(str, error.path))}: {error.message}")

    required = REQUIRED + ([] if args.live else REQUIRED_WITH_CAMERAS)
    for topic in required:
        if counts.get(topic, 0) == 0:
            failures.append(f"{topic}: missing (Foxglove needs it to show the yard)")

    for topic in sorted(counts):
        print(f"{topic}: {counts[topic]} messages")
    for failure in failures[:50]:
        print(f"FAILED {failure}")
    if len(failures) > 50:
        print(f"... and {len(failures) - 50} more failures")
    # A check per message, and the failures of schemas and topics besides.
    passed = sum(counts.values()) - failed_messages
    print(f"{passed} passed, {len(failures)} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
