"""Rerun recordings of generalisation runs: every stage of a pair, one recording per run.

The names people import, from the modules that hold them: :mod:`ptcore.viz.sinks` (where a
recording goes), :mod:`ptcore.viz.pair_logger` (what is logged, and the entity layout), :mod:`ptcore.viz.hooks`
(the pipeline hooks), :mod:`ptcore.viz.blueprints` (the layouts), :mod:`ptcore.viz.batch_index`
(a batch's summary and merge), :mod:`ptcore.viz.drawing` (colours and small geometry).

The entity layout of a pair (``pairs/<demo label>/<scene>``) is in :mod:`ptcore.viz.pair_logger`.

Sinks: a ``.rrd`` file (default), ``spawn`` (a local viewer) or ``connect`` (a running viewer's
gRPC URL). A batch records each pair from its own task (thread or Dask worker) as a recording of
its own (named by the pair; the viewer's sources panel lists them) under ``pairs/<group>`` (the
group: the demonstration's label, e.g. ``reshelving``), in one application per group
(:func:`pair_application_id`), so that one blueprint per group, sent once, lays out every pair of
it; an index recording holds the summary table (``run/summary``). The parts are merged into one
file with ``rerun rrd merge``; beside it each pair alone and the index alone
(:mod:`ptcore.viz.batch_index`). A batch pair's replay is thinned for size (:data:`BATCH_RATE`,
:data:`BATCH_MIN_MOTION`, ...): the robot's poses only where it moved, the plots at 10 Hz keeping
each bin's peak, camera pictures at half size, the contact force as its norm; and laid out in few
entities (the scene's primitives: :mod:`ptcore.viz.mujoco_compact`).
"""

from __future__ import annotations

from ptcore.viz.batch_index import finish_batch, log_summary
from ptcore.viz.blueprints import (
    VIEW_3D_BACKGROUND,
    expected_has,
    group_has,
    index_blueprint,
    pair_blueprint,
    run_blueprint,
)
from ptcore.viz.drawing import (
    DEMO_RGB,
    FUSED_RGB,
    ONLINE_RGB,
    REPLAY_RGB,
    SCORE_BARS,
    SELECTED_RGB,
    SOURCE_RGB,
    TARGET_RGB,
    _cell,
    _colormap,
    _ellipsoids,
    _frames,
    _lattice,
    _marker_radius,
    _peaks,
    _quat_from_matrix,
    _subsample,
)
from ptcore.viz.hooks import LoggerHooks, RerunHooks, rerun_hooks
from ptcore.viz.pair_logger import (
    BATCH_CONTROL_RATE,
    BATCH_IMAGE_SCALE,
    BATCH_MAX_POINTS,
    BATCH_MIN_MOTION,
    BATCH_RATE,
    PairLogger,
)
from ptcore.viz.sinks import (
    APP_ID,
    RerunSink,
    check_sink,
    close_recording,
    merge_recordings,
    open_recording,
    pair_application_id,
    pair_group,
    pair_prefix,
    pair_recording_id,
    recording,
    rerun_executable,
    screenshot,
)

__all__ = [
    "APP_ID",
    "VIEW_3D_BACKGROUND",
    "RerunSink",
    "check_sink",
    "recording",
    "open_recording",
    "close_recording",
    "PairLogger",
    "LoggerHooks",
    "RerunHooks",
    "rerun_hooks",
    "pair_prefix",
    "expected_has",
    "pair_blueprint",
    "run_blueprint",
    "index_blueprint",
    "finish_batch",
    "pair_application_id",
    "pair_group",
    "pair_recording_id",
    "group_has",
    "log_summary",
    "merge_recordings",
    "rerun_executable",
    "screenshot",
    # colours, batch thinning and drawing helpers, importable from here as before
    "BATCH_CONTROL_RATE",
    "BATCH_IMAGE_SCALE",
    "BATCH_MAX_POINTS",
    "BATCH_MIN_MOTION",
    "BATCH_RATE",
    "DEMO_RGB",
    "FUSED_RGB",
    "ONLINE_RGB",
    "REPLAY_RGB",
    "SCORE_BARS",
    "SELECTED_RGB",
    "SOURCE_RGB",
    "TARGET_RGB",
    "_cell",
    "_colormap",
    "_ellipsoids",
    "_frames",
    "_lattice",
    "_marker_radius",
    "_peaks",
    "_quat_from_matrix",
    "_subsample",
]
