"""Copy an MCAP trial record by record with plain `mcap`, editing its messages on the way:
for damage the project's own recorder would refuse to write (a message on a channel no record
defines, a log time past 2^63, a payload with NaN)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer

# edit(topic, channel id in the copy, log time ns, payload) -> (channel id, log time, payload)
Edit = Callable[[str, int, int, bytes], tuple[int, int, bytes]]


def copy_mcap(source: Path, out: Path, edit: Edit) -> None:
    """Write `source` again to `out` (schemas, channels, metadata, attachments, then every
    message in file order through `edit`)."""
    with source.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        with source.open("rb") as again:
            metadata = [(m.name, dict(m.metadata)) for m in make_reader(again).iter_metadata()]
        with source.open("rb") as again:
            attachments = list(make_reader(again).iter_attachments())
        with out.open("wb") as g:
            w = Writer(g)
            w.start(profile="", library="robotctl tests")
            schemas = {
                sid: w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
                for sid, s in summary.schemas.items()
            }
            channels = {
                cid: w.register_channel(
                    c.topic, c.message_encoding, schemas[c.schema_id], dict(c.metadata)
                )
                for cid, c in summary.channels.items()
            }
            for name, values in metadata:
                w.add_metadata(name, values)
            for a in attachments:
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                channel_id, log_time, data = edit(
                    channel.topic, channels[channel.id], message.log_time, bytes(message.data)
                )
                w.add_message(channel_id, log_time, data, message.publish_time)
            w.finish()
