"""Message decoding by channel encoding, with the MCAP ecosystem's own decoders.

``json`` is parsed here; ``cdr`` (``ros2msg`` schemas) by mcap-ros2-support, ``protobuf`` by
mcap-protobuf-support, ``ros1`` by mcap-ros1-support, and ``cdr`` with ``ros2idl`` schemas by
rosbags' type system; the connections of ROS 1 bags and sqlite3 rosbag2 recordings by rosbags' type
system too (their schema records bring their own decoder). A decoder is made once per channel, and
only for channels the reader needs.
"""

from __future__ import annotations

import json

__all__ = ["Decoders", "DecoderUnavailable", "SUPPORTED_ENCODINGS"]

# message encoding -> (python package, PyPI name)
SUPPORTED_ENCODINGS = {
    "json": (None, None),
    "cdr": ("mcap_ros2", "mcap-ros2-support"),
    "protobuf": ("mcap_protobuf", "mcap-protobuf-support"),
    "ros1": ("mcap_ros1", "mcap-ros1-support"),
}


class DecoderUnavailable(ValueError):
    """No decoder for a channel's encoding (not supported, or its package is not installed)."""


def _json(data: bytes):
    return json.loads(data)


class Decoders:
    """``decoder_for(schema, channel)`` -> ``bytes -> decoded`` (a dict for JSON, an object otherwise)."""

    def __init__(self):
        self._by_channel: dict = {}
        self._factories: dict = {}

    def decoder_for(self, schema, channel):
        make = getattr(schema, "make_decoder", None)
        if make is not None:  # a bag connection (ptcore.episodes.sources.BagSchema): rosbags' type system
            dec = self._by_channel.get(schema)
            if dec is None:
                dec = self._by_channel[schema] = make()
            return dec
        # keyed by content: the files of a rosbag2 folder reuse schema and channel ids for other things
        key = (
            (channel.message_encoding, None)
            if schema is None
            else (channel.message_encoding, schema.name, schema.encoding, bytes(schema.data))
        )
        dec = self._by_channel.get(key)
        if dec is None:
            dec = self._by_channel[key] = self._make(schema, channel)
        return dec

    def _factory(self, encoding: str):
        if encoding not in self._factories:
            module, package = SUPPORTED_ENCODINGS[encoding]
            try:
                mod = __import__(f"{module}.decoder", fromlist=["DecoderFactory"])
            except ImportError:
                raise DecoderUnavailable(
                    f"message encoding {encoding!r} needs the {package} package (pip install {package})"
                ) from None
            self._factories[encoding] = mod.DecoderFactory
        return self._factories[encoding]()  # a fresh factory: theirs cache decoders by schema id

    def _make(self, schema, channel):
        enc = channel.message_encoding
        sname = schema.name if schema is not None else "(no schema)"
        senc = schema.encoding if schema is not None else ""
        if enc == "json":
            return _json
        if enc not in SUPPORTED_ENCODINGS:
            raise DecoderUnavailable(
                f"type {sname}: message encoding {enc!r} has no decoder (supported: "
                f"{', '.join(SUPPORTED_ENCODINGS)}); convert the topic or leave it out of the profile"
            )
        if enc == "cdr" and senc == "ros2idl":
            return _rosbags_idl_decoder(schema)
        try:
            dec = self._factory(enc).decoder_for(enc, schema)
        except DecoderUnavailable:
            raise
        except Exception as exc:  # a schema the library cannot parse
            raise DecoderUnavailable(
                f"type {sname}: cannot parse its {senc or 'missing'} schema for {enc!r} messages "
                f"({type(exc).__name__}: {' '.join(str(exc).split())[:160]})"
            ) from None
        if dec is None:
            raise DecoderUnavailable(
                f"type {sname}: {enc!r} messages with a {senc or 'missing'!r} schema have no decoder"
            )
        return dec


def _rosbags_idl_decoder(schema):
    try:
        # heavy, imported on first use: rosbags
        from rosbags.typesys import Stores, get_types_from_idl, get_typestore
    except ImportError:
        raise DecoderUnavailable("ros2idl schemas need the rosbags package (pip install rosbags)") from None
    text = schema.data.decode()
    types = {}
    for part in text.split("=" * 80):
        part = part.strip()
        if part.startswith("IDL: "):
            part = part.split("\n", 1)[1] if "\n" in part else ""
        # every dependency is in the schema text itself; rosbags' parser does not take #include
        part = "\n".join(line for line in part.splitlines() if not line.lstrip().startswith("#include"))
        if part.strip():
            types.update(get_types_from_idl(part))
    store = get_typestore(Stores.EMPTY)
    store.register(types)
    name = schema.name if "/msg/" in schema.name else schema.name.replace("/", "/msg/", 1)

    def decode(data: bytes):
        return store.deserialize_cdr(data, name)

    return decode
