"""Reading rosbag2 bags without ROS (``rosbags``): open a bag, decode it with the message definitions
it stores, and refuse what would be a silent wrong answer.

* :func:`open_reader`: a bag directory (``metadata.yaml`` + MCAP or SQLite files), or a file of one;
  :func:`mcap_file`: the one ``.mcap`` a path means (bag_replay, recover-bag).
* :func:`installed_types` / :func:`typestore_for`: the installed message definitions, found one way
  (:func:`share_dirs`: ``AMENT_PREFIX_PATH``, then the venv) by every tool (bag_record, bag_replay,
  dataset-from-bag, live_view).
* :func:`bag_typestore`: the bag's own definitions; a stored ``scene_decider_msgs`` definition must
  be the installed one (:func:`definition_problem`: RIHS01 of the text, not the hash the bag states).
* :func:`short_read`: an MCAP reader that meets a damaged record inside a chunk stops there
  without an error; what it read is compared with the file's summary statistics.
* :func:`decoded_messages` (of an open reader) and :func:`iter_bag_messages` (of a path): the
  decoded messages, with all of these checks.

Used by ``dataset-from-bag`` (:mod:`scene_decider.recorded_dataset`), ``live_view --bag``,
``bag_replay`` (its definition and count checks) and ``recover-bag``. No rclpy.
"""
from __future__ import annotations

import os
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

PKG = "scene_decider_msgs"


class BagError(ValueError):
    """A bag cannot be read or converted (unreadable, missing topics, too short); the message names the bag."""


def _metadata_files(meta: Path) -> list[Path]:
    """The storage files metadata.yaml names (checked: storage mcap, exactly one file, which exists)."""
    import yaml

    try:
        doc = yaml.safe_load(meta.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise BagError(f"{meta}: not readable as YAML ({' '.join(str(exc).split())})") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{meta}: no rosbag2_bagfile_information mapping (not a rosbag2 metadata file)")
    if info.get("storage_identifier") != "mcap":
        raise BagError(f"{meta}: storage {info.get('storage_identifier')!r} is not mcap")
    paths = info.get("relative_file_paths")
    if not isinstance(paths, list) or not all(isinstance(f, str) and f for f in paths):
        raise BagError(f"{meta}: relative_file_paths must be a list of file names, got {paths!r}")
    if len(paths) != 1:
        raise BagError(f"{meta}: {len(paths)} storage files; this tool reads bags with one")
    f = meta.parent / Path(paths[0]).name
    if not f.is_file():
        raise BagError(f"{meta}: names the storage file {paths[0]!r}, but {f} does not exist")
    return [f]


def mcap_file(path: str | Path, metadata: bool = True) -> Path:
    """The one MCAP file ``path`` means (bag_replay, recover-bag and the hint of :func:`open_reader`).

    ``path`` itself when it is a ``.mcap`` file; of a directory, the storage file its
    ``metadata.yaml`` names (checked: storage mcap, one file, which exists), and without one, or with
    ``metadata`` False (recovering a bag: its metadata may be what is broken), its only ``*.mcap``.
    :class:`BagError` naming the path otherwise.
    """
    path = Path(path)
    if path.is_dir():
        meta = path / "metadata.yaml"
        if metadata and meta.is_file():
            return _metadata_files(meta)[0]
        found = sorted(path.glob("*.mcap"))
        if len(found) == 1:
            return found[0]
        no_meta = "" if meta.is_file() else "no metadata.yaml and "
        raise BagError(f"{path}: {no_meta}{len(found)} .mcap files (need exactly one)")
    if not path.exists():
        raise BagError(f"{path}: no such bag directory or .mcap file")
    if path.suffix == ".mcap" and path.is_file():
        return path
    raise BagError(f"{path}: not a bag directory or .mcap file")


def open_reader(path: Path):
    """An open ``rosbags`` Reader of the bag directory ``path`` (or of the directory of its file); close it."""
    from rosbags.rosbag2 import Reader

    if path.is_file() and (path.parent / "metadata.yaml").exists():
        path = path.parent
    if not path.exists():
        raise BagError(f"{path}: no such bag directory")
    if not (path / "metadata.yaml").exists():
        try:
            mcap_file(path, metadata=False)
            hint = (f"; an MCAP file without one (a recorder that was killed, or another writer): "
                    f"'scene-decider recover-bag {path} NEW_BAG' writes a finalized bag of it")
        except BagError:
            hint = ""
        raise BagError(f"{path}: not a rosbag2 bag directory (no metadata.yaml){hint}")
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises its own ReaderError and OSErrors
        raise BagError(f"{path}: cannot open bag: {' '.join(str(exc).split())}") from exc
    return reader


def summary_counts(summary) -> dict[str, int] | None:
    """topic -> number of messages an MCAP summary's statistics state; None without statistics."""
    if summary is None or summary.statistics is None:
        return None
    counts: dict[str, int] = {}
    for cid, n in summary.statistics.channel_message_counts.items():
        channel = summary.channels.get(cid)
        if channel is not None:
            counts[channel.topic] = counts.get(channel.topic, 0) + n
    return counts


def short_read(stated: dict[str, int] | None, read: dict[str, int], topics: Sequence[str]) -> str | None:
    """Why the messages ``read`` per topic (of ``topics``) are fewer than ``stated``; None when they are not.

    A reader that meets a damaged record inside an MCAP chunk stops there without an error, so what
    it read is compared with the file's own statistics (None: nothing to compare with).
    """
    if stated is None:
        return None
    short = [(t, read.get(t, 0), stated[t]) for t in sorted(set(topics) & set(stated)) if read.get(t, 0) < stated[t]]
    if not short:
        return None
    return (f"truncated or corrupted: read {sum(g for _, g, _ in short)} of the {sum(n for _, _, n in short)} "
            f"messages its MCAP summary states on {', '.join(t for t, _, _ in short)} (the reader stopped at a "
            f"damaged record)")


def mcap_summary(f: Path):
    """The summary section of the MCAP file ``f`` (None when it has none); :class:`BagError` when unreadable."""
    from mcap.reader import make_reader

    try:
        with open(f, "rb") as fh:
            return make_reader(fh).get_summary()
    except Exception as exc:  # noqa: BLE001 - untrusted bytes: any failure is an unreadable file
        raise BagError(f"{f}: not a readable MCAP file ({type(exc).__name__}: {exc})") from None


def stated_counts(bag: Path) -> dict[str, int] | None:
    """topic -> message count the summaries of a bag directory's MCAP files state (None: not MCAP, or no statistics)."""
    import yaml

    try:
        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        files = [bag / Path(f).name for f in info["relative_file_paths"]]
    except (OSError, KeyError, TypeError, yaml.YAMLError):
        return None
    total: dict[str, int] = {}
    for f in files:
        if f.suffix != ".mcap":
            return None
        try:
            counts = summary_counts(mcap_summary(f))
        except BagError:  # an unreadable summary: the reader reports the file itself
            return None
        if counts is None:
            return None
        for t, n in counts.items():
            total[t] = total.get(t, 0) + n
    return total


def is_idl(fmt) -> bool:
    """Whether a stored definition's format (rosbags' MessageDefinitionFormat, or an MCAP schema encoding) is IDL."""
    return getattr(fmt, "name", fmt) in ("IDL", "ros2idl", "omgidl")


def stored_types(type_name: str, text: str, fmt="ros2msg") -> dict:
    """rosbags types of a definition ``text`` a bag stores for ``type_name``: ``ros2msg`` (dependencies after
    ``MSG:`` lines) or ``ros2idl`` (sections after ``IDL:`` lines). Raises rosbags' errors for text it cannot parse
    (rosbags' IDL parser does not read the annotations rosidl's generated .idl files carry)."""
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    if not is_idl(fmt):
        return get_types_from_msg(text, type_name)
    sep = "=" * 80 + "\n"
    sections = [part.split("\n", 1)[1] for part in text.split(sep)[1:]] if text.startswith(sep + "IDL: ") else [text]
    types: dict = {}
    for idl in sections:
        types.update(get_types_from_idl(idl))
    return types


def definition_hash(type_name: str, text: str, fmt="ros2msg") -> str:
    """RIHS01 hash of the stored definition ``text`` (:func:`stored_types`) of ``type_name``.

    Types of the text that a Jazzy typestore already has (std_msgs/Header, ...) keep the store's
    definition. Raises rosbags' errors for text it cannot parse.
    """
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register({k: v for k, v in stored_types(type_name, text, fmt).items() if k not in store.types})
    return store.hash_rihs01(type_name)


def definition_problem(topic: str, type_name: str, text: str, installed, fmt="ros2msg", stated: str = ""
                       ) -> str | None:
    """Why the definition ``text`` a bag stores for ``type_name`` is not the installed one; None if it is.

    Compares RIHS01 hashes: of the stored definition (computed from its text, not the hash the bag
    states) and of the type in the typestore ``installed``. A ``ros2idl`` text that rosbags cannot
    parse is checked by the hash the bag states (``stated``), the only one there is. Types
    ``installed`` does not know, and bags that store no definition, are not checked here.
    """
    if not text or type_name not in installed.types:
        return None
    want = installed.hash_rihs01(type_name)
    source = "in the bag"
    try:
        got = definition_hash(type_name, text, fmt)
    except Exception as exc:  # noqa: BLE001 - rosbags' TypesysError for text it cannot parse
        if not is_idl(fmt):
            return (f"the message definition of {type_name} stored in the bag cannot be parsed (corrupted?): "
                    f"{' '.join(str(exc).split())[:120]}")
        if not stated.startswith("RIHS01_"):
            return (f"the ros2idl definition of {type_name} stored in the bag is one rosbags cannot parse, and the "
                    f"bag states no RIHS01 hash for it: it cannot be checked against the installed one")
        got, source = stated, "stated in the bag"
    if got == want:
        return None
    return (f"topic {topic} ({type_name}) was recorded with another definition of that message than the installed "
            f"one (RIHS01 {got[7:19]}... {source}, {want[7:19]}... installed): recorded by another version of "
            f"{type_name.split('/')[0]}; use that version to read it")


def installed_store():
    """A Jazzy typestore with the installed scene_decider_msgs definitions."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(installed_types())
    return store


def bag_typestore(connections, path: Path | str = "") -> object:
    """A Jazzy typestore with the bag's own message definitions (installed ones as a fallback)."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    installed = None
    for c in connections:
        text = getattr(c.msgdef, "data", "") if c.msgdef is not None else ""
        fmt = getattr(c.msgdef, "format", "ros2msg")
        ours = c.msgtype.startswith(PKG + "/")
        if text and ours:
            installed = installed or installed_store()
            problem = definition_problem(c.topic, c.msgtype, text, installed, fmt, getattr(c, "digest", "") or "")
            if problem is not None:
                raise BagError(f"{path}: {problem}")
        if c.msgtype in store.types or c.msgtype in types:
            continue
        if text:
            try:
                types.update(stored_types(c.msgtype, text, fmt))
            except Exception as exc:  # noqa: BLE001 - rosbags' TypesysError for text it cannot parse
                if is_idl(fmt) and ours:  # checked above by its stated hash: the installed definitions
                    types.update(installed_types())
                    continue
                what = ("is ros2idl that rosbags cannot parse" if is_idl(fmt) else "cannot be parsed (corrupted?)")
                raise BagError(f"{path}: the message definition of {c.msgtype} stored in the bag {what}: "
                               f"{' '.join(str(exc).split())[:120]}") from None
        elif ours:
            types.update(installed_types())
    store.register(types)
    return store


def share_dirs() -> list[Path]:
    """Where installed message definitions are looked for, in order: ``share/`` of every
    ``AMENT_PREFIX_PATH`` entry (a sourced ROS / colcon install), then of ``sys.prefix`` (the venv)."""
    dirs = [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    dirs.append(Path(sys.prefix) / "share")
    return dirs


def package_types(pkg: str) -> dict:
    """rosbags types of every ``.msg`` of ``pkg`` in the first of :func:`share_dirs` that has ``pkg/msg/``
    (FileNotFoundError when none has)."""
    from rosbags.typesys import get_types_from_msg

    msg_dir = next((d / pkg / "msg" for d in share_dirs() if (d / pkg / "msg").is_dir()), None)
    if msg_dir is None:
        raise FileNotFoundError(f"no {pkg}/msg/ under {', '.join(str(d) for d in share_dirs())}")
    types = {}
    for f in sorted(msg_dir.glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"{pkg}/msg/{f.stem}"))
    return types


def installed_types() -> dict:
    """Every installed scene_decider_msgs definition (:func:`package_types`; empty when not installed): the
    definitions of bags that store none, and the reference of the RIHS01 check of those that do."""
    try:
        return package_types(PKG)
    except FileNotFoundError:
        return {}


def typestore_for(type_names, store=None) -> object:
    """A ``rosbags`` Jazzy typestore (or ``store``) that also knows ``type_names``' packages (installed .msg files,
    :func:`package_types`: FileNotFoundError for a package not installed)."""
    from rosbags.typesys import Stores, get_typestore

    store = store if store is not None else get_typestore(Stores.ROS2_JAZZY)
    bad = [t for t in type_names if len(t.split("/")) not in (2, 3)]
    if bad:
        raise ValueError(f"not a ROS message type name: {bad[0]!r}")
    for pkg in sorted({t.split("/")[0] for t in type_names}):
        if any(name.startswith(f"{pkg}/") for name in store.types):
            continue  # a package rosbags ships (std_msgs, diagnostic_msgs, ...)
        store.register(package_types(pkg))
    return store


def decoded_messages(reader, connections, path: str | Path) -> Iterator[tuple[object, int, object]]:
    """(connection, log time ns, decoded message) of ``connections`` of the open rosbags ``reader``, in log-time order.

    Decoded with the bag's own definitions (:func:`bag_typestore`); after the last message the
    counts read are compared with the MCAP summaries (:func:`short_read`). :class:`BagError` naming
    ``path`` for a message that does not decode or a read that stopped early.
    """
    store = bag_typestore(connections, path)
    read: dict[str, int] = {}
    for conn, log_ns, raw in reader.messages(connections=connections):
        try:
            msg = store.deserialize_cdr(raw, conn.msgtype)
        except Exception as exc:
            raise BagError(f"{path}: cannot decode a {conn.msgtype} message on {conn.topic} at log time "
                           f"{log_ns} ns: {exc}") from exc
        read[conn.topic] = read.get(conn.topic, 0) + 1
        yield conn, log_ns, msg
    problem = short_read(stated_counts(reader.path), read, [c.topic for c in connections])
    if problem is not None:
        raise BagError(f"{path}: {problem}")


def iter_bag_messages(path: str | Path, topics: Sequence[str] = ()) -> Iterator[tuple[str, str, int, object]]:
    """(topic, type, log time ns, decoded message) of a bag, in log-time order (all topics when empty)."""
    path = Path(path)
    reader = open_reader(path)
    try:
        conns = [c for c in reader.connections if not topics or c.topic in topics]
        for conn, log_ns, msg in decoded_messages(reader, conns, path):
            yield conn.topic, conn.msgtype, log_ns, msg
    finally:
        reader.close()
