"""The ``episode`` metadata record: values are strings in MCAP, JSON-encoded when they are not strings."""

from __future__ import annotations

import json

from ptcore.io import jsonable as _jsonable

METADATA_NAME = "episode"


def _decode_metadata_value(value: str):
    try:
        return json.loads(value)
    except (json.JSONDecodeError, ValueError):
        return value


def _encode_metadata_value(value) -> str:
    if isinstance(value, str):
        # a string that would parse as JSON (e.g. "3" or "true") is quoted so it reads back a string
        try:
            json.loads(value)
        except (json.JSONDecodeError, ValueError):
            return value
    return json.dumps(_jsonable(value), sort_keys=True, allow_nan=False)
