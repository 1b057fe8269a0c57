"""Pictures of the pipeline: Rerun recordings of every stage (:mod:`ptcore.viz.rerun_log` names
them all: sinks, the pair logger, hooks, blueprints, the batch index) and the MuJoCo scene in Rerun
(:mod:`ptcore.viz.mujoco_scene`)."""

import os

# A file sink that fails (a full disk) is reported once, by the output guard naming the .rrd
# (ptcore.viz.sinks.close_recording); Rerun's own log lines about it would repeat it in three more
# lines. Set before rerun is first imported (its logger reads RUST_LOG then); a RUST_LOG of the
# user's own is kept.
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd=off,re_sdk::recording_stream=off")
