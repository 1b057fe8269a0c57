"""Rerun recordings of generalisation runs: every stage of a pair, one recording per run.

The names people import, from the modules that hold them: :mod:`ptcore.viz.sinks` (where a
recording goes), :mod:`ptcore.viz.pair_logger` (what is logged, below), :mod:`ptcore.viz.hooks`
(the pipeline hooks), :mod:`ptcore.viz.blueprints` (the layouts), :mod:`ptcore.viz.batch_index`
(a batch's summary and merge), :mod:`ptcore.viz.drawing` (colours and small geometry).

Entity layout per pair, under ``pairs/<demo label>/<scene>`` (= P):

    P/world                          base frame, z up (3-D view)
    P/world/{source,target}/keypoints     demonstration-scene and new-scene keypoints (labels = ids)
    P/world/{source,target}/points        the scenes' point clouds (subsampled)
    P/world/{source,target}/camera        camera pose + pinhole; .../image the colour image,
                                          .../tags the detected tag outlines, .../keypoints projected
    P/world/correspondences          source -> target segments
    P/world/deformation/{source,mapped}   a lattice of lines and its image under phi (paper Fig. 2),
                                          mapped lines coloured by the map's posterior std
    P/world/demo/{path,frames,stiffness}  the demonstration, orientation frames, stiffness ellipsoids
    P/world/transported/{path,labels,uncertainty,frames,stiffness,ee}
                                          transported labels coloured and sized by their std, 2-sigma
                                          ellipsoids, frames, stiffness, and the moving end effector
    P/world/replay/{path,ee}         the executed replay
    P/world/stream/keypoints         a moving scene: the keypoints the simulated camera observed, on the timeline
    P/world/deformation/online       the lattice under the online policy's map at its updates (timeline, red)
    P/plots/{std/position,std/velocity,det_J}   along the labels
    P/replay/{force/{norm,x,y,z},uncertainty}  contact force on the arm, the policy's uncertainty

Time-varying entities use one timeline, ``time`` (seconds from the start of the skill): the
labels at their stamps, the replay at its simulated time.
    P/metrics                        the pair's summary row (markdown)
    run/summary                      the batch summary table (markdown)

Sinks: a ``.rrd`` file (default), ``spawn`` (a local viewer) or ``connect`` (a running viewer's
gRPC URL). A batch records each pair from its own task (thread or Dask worker) as a recording of
its own (named by the pair; the viewer's sources panel lists them) under ``pairs/<group>`` (the
group: the demonstration's label, e.g. ``reshelving``), in one application per group
(:func:`pair_application_id`), so that one blueprint per group, sent once, lays out every pair of
it; an index recording holds the summary table (``run/summary``). The parts are merged into one
file with ``rerun rrd merge``. A batch pair's replay is thinned for size (:data:`BATCH_RATE`,
:data:`BATCH_MIN_MOTION`, ...): the robot's poses only where it moved, the plots at 10 Hz keeping
each bin's peak, camera pictures at half size, the contact force as its norm.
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
