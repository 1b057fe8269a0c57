"""Episodes as MCAP files, rosbag2 folders (mcap or sqlite3 storage) or ROS 1 bags: typed dataclasses,
a streaming reader, an atomic writer.

>>> from ptcore.episodes import read_episode, write_episode, Episode, CameraFrame, PointCloud
See docs/episodes.md for the topics, schemas and metadata keys.
"""

from ptcore.episodes.io import (
    LABEL_TOPICS,
    METADATA_NAME,
    OBSERVATION_TOPICS,
    OUTPUT_FORMATS,
    EpisodeError,
    episode_role,
    finite_difference_angular_velocities,
    finite_difference_velocities,
    iter_messages,
    read_episode,
    read_metadata,
    write_episode,
)
from ptcore.episodes.profile import ROLE_TOPICS, ProfileError, RecordingProfile, as_profile, load_profile
from ptcore.episodes.schemas import SCHEMAS, TOPIC_SCHEMAS
from ptcore.episodes.sources import RECORDING_KINDS, discover_episodes, is_rosbag2, recording_kind
from ptcore.episodes.types import ROLES, CameraFrame, Episode, PointCloud

__all__ = [
    "Episode",
    "CameraFrame",
    "PointCloud",
    "ROLES",
    "read_episode",
    "write_episode",
    "read_metadata",
    "iter_messages",
    "EpisodeError",
    "episode_role",
    "OUTPUT_FORMATS",
    "finite_difference_velocities",
    "finite_difference_angular_velocities",
    "RecordingProfile",
    "ProfileError",
    "load_profile",
    "as_profile",
    "ROLE_TOPICS",
    "discover_episodes",
    "is_rosbag2",
    "recording_kind",
    "RECORDING_KINDS",
    "SCHEMAS",
    "TOPIC_SCHEMAS",
    "LABEL_TOPICS",
    "OBSERVATION_TOPICS",
    "METADATA_NAME",
]
