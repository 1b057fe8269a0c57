"""Training datasets from generated episodes: one writer per format (LeRobot v3.0, robomimic HDF5, MCAP).

Layout of a dataset folder ``DATASET/`` (the contract of ``pt generate``; docs/datasets.md)::

    DATASET/lerobot/                   a LeRobot v3.0 root (meta/info.json, meta/stats.json, meta/tasks.parquet,
                                       meta/episodes/chunk-*/file-*.parquet, data/chunk-*/file-*.parquet,
                                       videos/observation.images.<camera>/chunk-*/file-*.mp4)
    DATASET/robomimic/dataset.hdf5     robomimic HDF5 (data/demo_<k>/..., mask/train, mask/valid, ...)
    DATASET/mcap/episode_<k>.mcap      one MCAP per episode (Foxglove schemas)
    DATASET/failed/{lerobot,robomimic,mcap}/...   the episodes whose replay failed, same formats, with the reason

Use::

    from ptcore.datasets import open_writers, existing_episodes

    done = existing_episodes("DATASET")               # what an earlier (maybe killed) run committed
    skip = {e.index for e in done}
    with open_writers("DATASET", formats=("lerobot", "robomimic", "mcap"), fps=20) as writers:
        for ep in generated:                           # ptcore.datasets.RecordedEpisode
            if ep.index not in skip:
                writers.add_episode(ep)                # success -> DATASET/..., failure -> DATASET/failed/...
    # leaving the block commits; an exception inside it still commits what was added before it

Indices. ``RecordedEpisode.index`` is the generator's own number for the attempt (unique within the dataset
over all runs, e.g. its position in the seed sequence; a second run appends with new numbers). Each split
(successes, failures) numbers its episodes 0, 1, 2, ... in the order they are added, as LeRobot requires of
``episode_index``; that number is LeRobot's ``episode_index``, robomimic's ``demo_<k>`` and MCAP's
``episode_<k>``, and every format records beside it the generator's index and seed (LeRobot: columns
``attempt_index`` and ``seed`` of meta/episodes; robomimic: attrs of data/demo_<k>; MCAP: the ``episode``
metadata record).

Commits. Episodes are streamed to new part files (never to the files an earlier commit wrote) and become
part of the dataset at a commit: every ``commit_every`` episodes, at ``commit()`` and at ``close()``. A kill
(SIGKILL, power loss) between commits leaves the dataset as the last commit left it: the next
``open_writers`` or ``existing_episodes`` sees exactly the committed episodes, and ``open_writers`` (or
``recover(root)``) removes the parts of the interrupted commit. Nothing already committed is ever rewritten,
except the small index files (LeRobot's meta/info.json, meta/stats.json, meta/tasks.parquet; robomimic's
dataset.hdf5 index), which are replaced atomically through :class:`ptcore.io.OutputGuard`.
"""

from __future__ import annotations

from ptcore.datasets.episode import ACTION_KEYS, LOW_DIM_KEYS, RecordedEpisode
from ptcore.datasets.writers import FORMATS, DatasetWriters, ExistingEpisode, existing_episodes, open_writers, recover

__all__ = [
    "ACTION_KEYS",
    "LOW_DIM_KEYS",
    "RecordedEpisode",
    "FORMATS",
    "DatasetWriters",
    "ExistingEpisode",
    "existing_episodes",
    "open_writers",
    "recover",
]
