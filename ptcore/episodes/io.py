"""Episode reading and writing under one import (kept for code that imports ``ptcore.episodes.io``).

The reader is :mod:`ptcore.episodes.reader`, the writer :mod:`ptcore.episodes.writer`.
"""

from ptcore.episodes.metadata import METADATA_NAME
from ptcore.episodes.reader import (
    LABEL_TOPICS,
    OBSERVATION_TOPICS,
    EpisodeError,
    episode_role,
    finite_difference_angular_velocities,
    finite_difference_velocities,
    iter_messages,
    read_episode,
    read_metadata,
    resolve_roles,
)
from ptcore.episodes.writer import OUTPUT_FORMATS, write_episode

__all__ = [
    "EpisodeError",
    "read_episode",
    "write_episode",
    "iter_messages",
    "read_metadata",
    "resolve_roles",
    "OUTPUT_FORMATS",
    "episode_role",
    "finite_difference_velocities",
    "finite_difference_angular_velocities",
    "LABEL_TOPICS",
    "OBSERVATION_TOPICS",
    "METADATA_NAME",
]
