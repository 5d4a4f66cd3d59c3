"""``scene-decider recover-bag IN OUT``: what a killed recorder left, as a finalized bag.

    scene-decider recover-bag bags/drive bags/drive_recovered

A recorder killed before it could finalize (SIGKILL, power loss, out of memory) leaves an MCAP
file without its summary and no ``metadata.yaml``; ``bag_replay``, ``dataset-from-bag`` and
``live_view --bag`` refuse it (truncated). This reads the file from its start with MCAP's stream
reader, record by record, up to the first incomplete or damaged record, and writes the schemas,
channels and messages read so far into a new bag directory ``OUT`` (rosbag2 + MCAP, finalized:
summary, statistics and ``metadata.yaml``), which the tools then read. What the recorder still
held in memory, and everything after a damaged record, is lost: the message says how many
messages were recovered and where the file stopped being readable. ``bag_record`` closes a chunk
every 64 KiB and at least every second, so that is about the last second of the recording. A file
cut or damaged only after its data section (in the summary: indexes, statistics, footer) gives back
every message, and the message says so.

Messages keep their recorded CDR bytes and log times; each channel keeps its topic, type,
message definition (its RIHS01 hash is computed from it) and serialization format; the offered
QoS profiles are not carried over. Channels with one topic, type and serialization format (two
publishers, or a writer that registered a topic twice) become one connection when their
definitions agree; with different definitions the file is refused (one line). Memory: the messages
read are held in memory (uncompressed) before the new bag is written, so recovering needs RAM for
all of them: at least the file's size (a 1 GB recording: 1 GB or more). The new bag is written into a
temporary sibling directory (``.OUT.recovering-*``) and renamed to ``OUT`` only once complete, so a
failure while writing (disk full, permissions) leaves nothing at ``OUT`` (only a recover-bag killed
meanwhile leaves its ``.OUT.recovering-*`` behind, to delete). Exit status 0; 2 with one
line when ``IN`` holds no readable MCAP start or no message, ``OUT`` exists, or writing fails. No rclpy.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path


class RecoverError(ValueError):
    """Nothing can be recovered (no MCAP file, no message), or the output exists; the message says why."""


@dataclass
class Recovered:
    """What the stream reader read before it stopped."""

    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # id -> (name, encoding, text)
    channels: dict[int, tuple[str, int, str]] = field(default_factory=dict)  # id -> (topic, schema id, encoding)
    messages: list[tuple[int, int, bytes]] = field(default_factory=list)  # (channel id, log time ns, data)
    stopped: str = ""  # why reading stopped before the footer ('' : the file is complete)
    offset: int = 0  # [bytes] the end of the last complete record
    data_end: bool = False  # the DataEnd record was read: every message of the file is in ``messages``


def source_file(path: str | Path) -> Path:
    """The MCAP file of ``path``: a ``.mcap`` file itself or the one ``*.mcap`` of a directory (its metadata.yaml,
    if any, is not read: :func:`scene_decider.bag_reading.mcap_file`)."""
    from scene_decider.bag_reading import BagError, mcap_file

    try:
        return mcap_file(path, metadata=False)
    except BagError as exc:
        raise RecoverError(str(exc)) from None


def read_stream(file: Path) -> Recovered:
    """Schemas, channels and messages of ``file`` up to its first incomplete or damaged record."""
    from mcap.records import Channel, DataEnd, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    out = Recovered()
    with open(file, "rb") as fh:
        reader = StreamReader(fh, validate_crcs=True, record_size_limit=1 << 30)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    out.schemas[record.id] = (record.name, record.encoding, record.data.decode("utf-8", "replace"))
                elif isinstance(record, Channel):
                    out.channels[record.id] = (record.topic, record.schema_id, record.message_encoding)
                elif isinstance(record, Message):
                    out.messages.append((record.channel_id, record.log_time, bytes(record.data)))
                elif isinstance(record, DataEnd):
                    out.data_end = True
                elif isinstance(record, Footer):
                    break
                out.offset = fh.tell()
            else:
                out.stopped = "no footer"
        except Exception as exc:  # noqa: BLE001 - a cut or damaged record: what came before is kept
            detail = " ".join(str(exc).split())
            kind = type(exc).__name__ if type(exc).__name__ != "error" else f"{type(exc).__module__}.error"
            out.stopped = ("the file ends inside a record" if kind == "EndOfFile" and not detail
                           else f"{kind}: {detail or 'no detail'}"[:200])
    return out


def recover(src: str | Path, out: str | Path) -> dict:
    """Write what :func:`read_stream` gets from ``src`` into the new bag directory ``out``; a summary dict."""
    out = Path(out)
    if out.exists():
        raise RecoverError(f"{out}: exists (the recovered bag goes into a new directory)")
    file = source_file(src)
    got = read_stream(file)
    usable = {cid: ch for cid, ch in got.channels.items() if ch[1] in got.schemas}
    messages = [m for m in got.messages if m[0] in usable]
    if not messages:
        raise RecoverError(f"{file}: no complete message before {got.stopped or 'the end'} (at byte "
                           f"{got.offset}): nothing to recover")
    # one rosbag2 connection per (topic, type, encoding): channels that share them (two publishers, or a writer
    # that registered a topic twice) are merged when their definitions agree
    merged: dict[tuple[str, str, str], tuple[int, str]] = {}  # key -> (first channel id, definition text)
    first_of = {}
    for cid, (topic, sid, encoding) in sorted(usable.items()):
        name, _, text = got.schemas[sid]
        key = (topic, name, encoding or "cdr")
        if key in merged and merged[key][1] != text:
            raise RecoverError(f"{file}: channels {merged[key][0]} and {cid} both carry {topic} ({name}) with "
                               f"different message definitions: they cannot be one rosbag2 connection")
        merged.setdefault(key, (cid, text))
        first_of[cid] = merged[key][0]
    out.parent.mkdir(parents=True, exist_ok=True)
    # written under a temporary sibling directory, renamed to ``out`` once complete (same file system)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.recovering-", dir=out.parent))
    try:
        counts = _write_bag(staging / out.name, got, usable, messages, first_of)  # the bag's file is named after it
        os.rename(staging / out.name, out)
    except Exception as exc:  # noqa: BLE001 - any writer failure: nothing at out, one line naming it
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else " ".join(str(exc).split())
        raise RecoverError(f"{out}: cannot write the recovered bag ({type(exc).__name__}: {reason}); nothing "
                           f"was written there") from exc
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return {"source": str(file), "out": str(out), "messages": len(messages), "topics": counts,
            "complete": not got.stopped, "data_complete": got.data_end, "stopped": got.stopped,
            "readable_bytes": got.offset,
            "file_bytes": file.stat().st_size}


def _write_bag(out: Path, got: Recovered, usable: dict, messages: list, first_of: dict) -> dict[str, int]:
    """Write the finalized rosbag2 + MCAP bag directory ``out``; messages per topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    from scene_decider.bag_reading import definition_hash

    counts: dict[str, int] = {}
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for cid, (topic, sid, encoding) in sorted(usable.items()):
            if first_of[cid] != cid:
                continue
            name, schema_encoding, text = got.schemas[sid]
            try:
                rihs01 = definition_hash(name, text, schema_encoding)
            except Exception:  # noqa: BLE001 - a definition rosbags cannot parse: no hash (the readers say so)
                rihs01 = "RIHS01_" + "0" * 64
            conns[cid] = writer.add_connection(topic, name, msgdef=text, rihs01=rihs01,
                                               serialization_format=encoding or "cdr")
        conns = {cid: conns[first] for cid, first in first_of.items()}
        for cid, log_ns, data in messages:
            writer.write(conns[cid], log_ns, data)
            counts[usable[cid][0]] = counts.get(usable[cid][0], 0) + 1
    return counts


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="scene-decider recover-bag", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", help="the bag directory (or its .mcap file) a killed recorder left")
    p.add_argument("out", help="new bag directory to write")
    ns = p.parse_args(argv)
    try:
        s = recover(ns.bag, ns.out)
    except (RecoverError, OSError) as exc:
        print(f"scene-decider recover-bag: error: {exc}", file=sys.stderr)
        return 2
    print(f"recovered {s['messages']} messages on {len(s['topics'])} topics into {s['out']}", flush=True)
    if s["complete"]:
        print(f"{s['source']} was complete: nothing was lost", flush=True)
    elif s["data_complete"]:
        print(f"{s['source']}: every message came back; the file is cut or damaged after its data section, in "
              f"its summary (readable up to byte {s['readable_bytes']} of {s['file_bytes']}: {s['stopped']}), "
              f"which the new bag has anew", flush=True)
    else:
        print(f"{s['source']}: readable up to byte {s['readable_bytes']} of {s['file_bytes']} ({s['stopped']}); "
              f"the tail after it is lost", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
