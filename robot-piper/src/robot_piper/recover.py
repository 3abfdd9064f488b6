"""Salvage a log that a kill cut off: the file has no summary (so viewers cannot seek it) and perhaps half a chunk.
Every whole record up to the cut is streamed into a new, indexed file; only the unfinished chunk is lost."""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer


@dataclass
class Recovered:
    messages: dict[str, int] = field(default_factory=dict)  # per topic
    attachments: int = 0
    metadata: int = 0
    complete: bool = False  # the source ended with its footer: nothing was lost
    cut: str = ""  # why reading stopped, when it did before the footer


def recover(source: str | Path, destination: str | Path) -> Recovered:
    """Rewrite `source` into `destination` (written aside, then renamed into place; `source` is left as it is)."""
    source, destination = Path(source), Path(destination)
    if source.resolve() == destination.resolve():
        raise ValueError(f"the output must differ from the input ({source}), which is kept as it is")
    if not source.is_file():
        raise ValueError(f"{source}: no such file")
    result = Recovered()
    partial = destination.with_name(f".{destination.name}.partial")
    try:
        _rewrite(source, partial, result)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    os.replace(partial, destination)
    return result


def _rewrite(source: Path, partial: Path, result: Recovered) -> None:
    schemas: dict[int, int] = {}  # source id -> destination id
    channels: dict[int, tuple[int, str]] = {}
    with source.open("rb") as src, partial.open("wb") as dst:
        writer = Writer(dst)
        records = StreamReader(src, validate_crcs=True).records
        try:
            first = next(records)
            if not isinstance(first, Header):
                raise McapError(f"the first record is a {type(first).__name__}, not a header")
            writer.start(profile=first.profile, library=first.library)
            for record in records:
                if isinstance(record, Schema):
                    schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel):
                    id_ = writer.register_channel(record.topic, record.message_encoding,
                                                  schemas.get(record.schema_id, 0), record.metadata)  # fmt: skip
                    channels[record.id] = (id_, record.topic)
                elif isinstance(record, Message) and record.channel_id in channels:
                    id_, topic = channels[record.channel_id]
                    writer.add_message(id_, record.log_time, record.data, record.publish_time, record.sequence)
                    result.messages[topic] = result.messages.get(topic, 0) + 1
                elif isinstance(record, Attachment):
                    writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type,
                                          record.data)  # fmt: skip
                    result.attachments += 1
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, record.metadata)
                    result.metadata += 1
                elif isinstance(record, Footer):
                    result.complete = True
        except (McapError, ValueError, EOFError, struct.error) as e:  # the cut: what the kill left unfinished
            if not channels and not result.attachments:
                why = f" ({e})" if str(e) else ""
                raise ValueError(f"{source}: not an MCAP log, or it holds no whole record{why}") from None
            result.cut = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        writer.finish()
