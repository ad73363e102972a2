#!/usr/bin/env python3
"""Validate a formica run.mcap with an independent reader (Foxglove's Python
`mcap` package): CRCs of every chunk and of the summary, the summary's
statistics against the messages actually read, and every message against
its channel's JSON schema (`jsonschema`). Prints per-topic message counts as
JSON on success; exits 1 with one line naming the problem otherwise.

    python3 tests/tools/validate_mcap.py runs/<run>/run.mcap
"""
import json
import sys
from collections import Counter

from jsonschema import Draft202012Validator
from mcap.reader import make_reader


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            return f"{path}: no summary section (not closed properly)"
        validators = {
            sid: Draft202012Validator(json.loads(s.data))
            for sid, s in summary.schemas.items()
        }
        for v in validators.values():
            Draft202012Validator.check_schema(v.schema)
        counts = Counter()
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "json" or schema.encoding != "jsonschema":
                return f"{channel.topic}: encoding {channel.message_encoding}/{schema.encoding}"
            doc = json.loads(message.data)
            errors = list(validators[schema.id].iter_errors(doc))
            if errors:
                return f"{channel.topic} seq {message.sequence}: {errors[0].message}"
            counts[channel.topic] += 1
        stated = summary.statistics.channel_message_counts
        for cid, ch in summary.channels.items():
            if stated.get(cid, 0) != counts[ch.topic]:
                return f"{ch.topic}: summary says {stated.get(cid, 0)} messages, read {counts[ch.topic]}"
        if sum(counts.values()) != summary.statistics.message_count:
            return "summary message count differs from the messages read"
        topics = {ch.topic for ch in summary.channels.values()}
        print(json.dumps({"topics": {t: counts[t] for t in sorted(topics)}}))
    return None


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print("usage: validate_mcap.py RUN.mcap", file=sys.stderr)
        sys.exit(2)
    err = main(sys.argv[1])
    if err:
        print(f"validate_mcap: {err}", file=sys.stderr)
        sys.exit(1)
