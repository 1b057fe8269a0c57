"""Training datasets from generated episodes: one writer per format (LeRobot v3.0, robomimic HDF5, MCAP)."""

from ptcore.datasets.episode import ACTION_KEYS, LOW_DIM_KEYS, RecordedEpisode
