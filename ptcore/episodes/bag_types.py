"""The message types of a bag's connections, resolved with rosbags' type system.

A type comes from the bag's own definition (a ROS 1 connection's ``message_definition``, a rosbag2
``message_definitions`` row, ``ros2msg`` or ``ros2idl``). Only a connection whose bag carries no
definition (rosbag2 before Iron, metadata versions up to 7, has none) takes the type from rosbags'
store of the distribution (Noetic for ROS 1, Humble for ROS 2), and then only when the bag's hash
for it agrees (ROS 1 md5sum; rosbag2 RIHS01 where the bag has one). A type resolved neither way is
a one-line :class:`DecoderUnavailable` for the topic that needs it; topics without a role are never
resolved, so a bag may carry types nobody can decode.
"""

from __future__ import annotations

from collections.abc import Callable

from ptcore.episodes.decoders import DecoderUnavailable
from ptcore.episodes.records import BagChannel, BagMessage, BagSchema, DamagedRecording

__all__ = ["BagTypes", "ros1_name", "bag_records", "bag_channels", "check_records", "iter_bag", "UnresolvedType"]


def ros1_name(msgtype: str) -> str:
    """rosbags' normalised ``pkg/msg/Name`` as ROS 1 writes it, ``pkg/Name`` (as MCAP ``ros1msg`` schemas name it)."""
    return msgtype.replace("/msg/", "/", 1)


def short_error(exc: Exception) -> str:
    """``Type: message`` of an exception, on one line, at most 200 characters."""
    text = " ".join(str(exc).split())
    return (f"{type(exc).__name__}: {text}" if text else type(exc).__name__)[:200]


class BagTypes:
    """``decoder(connection)`` -> ``bytes -> message`` for the connections of one bag.

    ros_version: 1 (messages in ROS 1 serialisation) or 2 (CDR).
    """

    def __init__(self, ros_version: int):
        self.ros1 = ros_version == 1
        self._fallback = None
        self._cache: dict = {}

    def _distro_store(self):
        # heavy, imported on first use: rosbags
        from rosbags.typesys import Stores, get_typestore

        if self._fallback is None:
            self._fallback = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        return self._fallback

    def decoder(self, conn) -> Callable[[bytes], object]:
        # heavy, imported on first use: rosbags
        from rosbags.interfaces import MessageDefinitionFormat

        name, fmt, text, digest = conn.msgtype, conn.msgdef.format, conn.msgdef.data or "", conn.digest or ""
        key = (name, fmt, text, digest)
        if key not in self._cache:
            if fmt != MessageDefinitionFormat.NONE and text.strip():
                store = self._from_definition(name, fmt, text, digest)
            else:
                store = self._from_distro(name, digest)
            deserialize = store.deserialize_ros1 if self.ros1 else store.deserialize_cdr
            self._cache[key] = lambda data, _d=deserialize, _n=name: _d(data, _n)
        return self._cache[key]

    def _shown(self, name: str) -> str:
        return ros1_name(name) if self.ros1 else name

    def _from_definition(self, name, fmt, text, digest):
        # heavy, imported on first use: rosbags
        from rosbags.interfaces import MessageDefinitionFormat
        from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

        store = get_typestore(Stores.EMPTY)
        try:
            if fmt == MessageDefinitionFormat.MSG:
                types = get_types_from_msg(text, name)
            else:
                types = {}
                sep = "=" * 80 + "\n"
                parts = text.split(sep)[1:] if text.startswith(f"{sep}IDL: ") else [text]
                for part in parts:
                    if part.startswith("IDL: "):
                        part = part.split("\n", 1)[1] if "\n" in part else ""
                    part = "\n".join(ln for ln in part.splitlines() if not ln.lstrip().startswith("#include"))
                    if part.strip():
                        types.update(get_types_from_idl(part))
            store.register(types)
            store.get_msgdef(name)
        except Exception as exc:  # rosbags' parser: TypesysError, its PEG errors, KeyError for a missing sub-type
            raise DecoderUnavailable(
                f"type {self._shown(name)}: the bag's message definition cannot be parsed ({short_error(exc)})"
            ) from None
        if self.ros1 and digest and digest != "*":
            md5 = store.generate_msgdef(name)[1]
            if md5 != digest:
                raise DecoderUnavailable(
                    f"type {self._shown(name)}: the bag's message definition does not match its "
                    f"md5sum ({digest} in the bag, {md5} computed): the connection record is damaged"
                )
        return store

    def _from_distro(self, name, digest):
        store = self._distro_store()
        distro = "Noetic" if self.ros1 else "Humble"
        if name not in store.fielddefs:
            raise DecoderUnavailable(
                f"type {self._shown(name)}: the bag has no message definition for it and it is not a "
                f"standard ROS {1 if self.ros1 else 2} type ({distro}); record with the type's "
                "definition (ROS 2: rosbag2 from Iron on stores them)"
            )
        if self.ros1 and digest != "*":
            md5 = store.generate_msgdef(name)[1]
            if md5 != digest:
                raise DecoderUnavailable(
                    f"type {self._shown(name)}: the bag has no message definition for it and its "
                    f"md5sum {digest or '(none)'} is not {distro}'s ({md5}): a type of the same "
                    "name but another layout cannot be read"
                )
        elif not self.ros1 and digest.startswith("RIHS01_"):
            have = store.hash_rihs01(name)
            if have != digest:
                raise DecoderUnavailable(
                    f"type {self._shown(name)}: the bag has no message definition for it and its "
                    f"hash {digest} is not {distro}'s ({have})"
                )
        return store


def bag_records(connections, ros_version: int) -> dict:
    """connection id -> (BagSchema, BagChannel) of rosbags connections, decoders made on first use."""
    # heavy, imported on first use: rosbags
    from rosbags.interfaces import MessageDefinitionFormat

    types = BagTypes(ros_version)
    ros1 = ros_version == 1
    out = {}
    for conn in connections:
        fmt = conn.msgdef.format
        has_def = fmt != MessageDefinitionFormat.NONE and bool((conn.msgdef.data or "").strip())
        encoding = (
            ""
            if not has_def
            else ("ros1msg" if ros1 else "ros2idl" if fmt == MessageDefinitionFormat.IDL else "ros2msg")
        )
        schema = BagSchema(
            id=conn.id,
            name=ros1_name(conn.msgtype) if ros1 else conn.msgtype,
            encoding=encoding,
            data=(conn.msgdef.data or "").encode(),
            make_decoder=lambda c=conn: types.decoder(c),
        )
        channel = BagChannel(
            id=conn.id, topic=conn.topic, message_encoding="ros1" if ros1 else "cdr", schema_id=conn.id
        )
        out[conn.id] = (schema, channel)
    return out


def bag_channels(records: dict) -> dict[str, tuple[str, str, str]]:
    """topic -> (type name, schema encoding, message encoding), as ``sources.channels_of`` lists MCAP channels."""
    out: dict[str, tuple[str, str, str]] = {}
    for schema, channel in records.values():
        out.setdefault(channel.topic, (schema.name, schema.encoding, channel.message_encoding))
    return out


class UnresolvedType(ValueError):
    """A role topic's type the bag does not define: ``file``, ``topic`` and the one-line ``what``."""

    def __init__(self, file, topic: str, what: str):
        self.file, self.topic, self.what = file, topic, what
        super().__init__(f"{file}: {topic}: {what}")


def check_records(records: dict, topics, file) -> None:
    """Make the decoder of every connection on ``topics``; the first that cannot be made is an UnresolvedType."""
    wanted = set(topics)
    for schema, channel in records.values():
        if channel.topic in wanted:
            try:
                schema.make_decoder()
            except DecoderUnavailable as exc:
                raise UnresolvedType(file, channel.topic, str(exc)) from None


def iter_bag(reader, records: dict, topics, state: dict, file, damaged: str):
    """(file, schema, channel, message) of an open rosbags reader's messages on ``topics`` (None: all).

    ``state`` tracks the last topic read; an error met on the way is a DamagedRecording of ``file``
    saying ``damaged`` and the cause.
    """
    wanted = None if topics is None else set(topics)
    conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
    if not conns:
        return  # rosbags reads every connection when given none
    it = reader.messages(connections=conns)
    while True:
        try:
            conn, ns, data = next(it)
        except StopIteration:
            break
        except Exception as exc:  # a chunk that does not decompress, a torn record, a damaged sqlite3 page
            raise DamagedRecording(file, f"{damaged} ({short_error(exc)})") from None
        schema, channel = records[conn.id]
        state["topic"] = channel.topic
        state["n"] = state.get("n", 0) + 1
        state["t"] = ns
        yield file, schema, channel, BagMessage(ns, data)
