"""Pipeline hooks that log each stage into Rerun: :class:`LoggerHooks` (a given
:class:`~ptcore.viz.pair_logger.PairLogger`) and :class:`RerunHooks` (a recording of its own,
opened when the keypoints are known and closed on leaving its ``with`` block)."""

from __future__ import annotations

import contextlib

from ptcore.viz.blueprints import expected_has, run_blueprint
from ptcore.viz.pair_logger import BATCH_IMAGE_SCALE, BATCH_MAX_POINTS, BATCH_MIN_MOTION, BATCH_RATE, PairLogger
from ptcore.viz.sinks import pair_application_id, pair_group, pair_prefix, pair_recording_id, recording


class LoggerHooks:
    """Pipeline hooks (:class:`ptcore.pipeline.Hooks`) that hand each stage's result to a :class:`PairLogger`."""

    wraps_stages = False

    def __init__(self, logger=None):
        self.logger = logger

    def call(self, stage, fn, *args, **kwargs):
        return fn(*args, **kwargs)

    def done(self, stage: str, value, **ctx) -> None:
        lg = self.logger
        if lg is None:
            return
        if stage == "keypoints":
            lg.ingest("source", value[0])
            lg.ingest("target", value[1])
        elif stage == "fit":
            lg.fit(value.map, ctx["paired"].source, ctx["paired"].target)
        elif stage == "transport":
            lg.transport(ctx["demo"].episode, value.episode, value.result, ctx["map"])
        elif stage == "replay":
            lg.replay(
                value.metrics,
                value.trajectory,
                scene=ctx.get("scene"),
                scene_params=ctx.get("scene_params"),
                scene_motion=ctx.get("scene_motion"),
            )
        elif stage == "library":
            lg.library(value, ctx.get("transports"), ctx.get("fusion"))
        elif stage == "metrics":
            lg.metrics(value)


class RerunHooks(LoggerHooks):
    """Pipeline hooks that open a recording for ``sink`` once the keypoints are known (its blueprint
    lays out what will be logged), log every stage into it, and close it with :meth:`close`."""

    def __init__(self, sink: dict, path=None, blueprint: bool = True, name: str | None = None):
        super().__init__(None)
        self.sink, self.path, self.blueprint, self.name = sink, path, blueprint, name
        self.rec = None
        self._replay = False
        self._open = contextlib.ExitStack()

    def done(self, stage: str, value, **ctx) -> None:
        if stage == "ingest":
            self.name = self.name or ctx.get("name")
            self._replay = bool(ctx["config"].replay.enabled) and ctx["task"].simulator is not None
        if stage == "keypoints" and self.rec is None:
            # a batch's pair: its own recording, named by the pair, in its group's application (whose
            # blueprint the batch sends once: :func:`finish_batch`)
            per_pair = bool(self.sink.get("per_pair"))
            sink = (
                dict(self.sink, recording_id=pair_recording_id(self.sink.get("recording_id"), self.name))
                if per_pair
                else self.sink
            )
            bp = (
                run_blueprint([(self.name, expected_has(value[0], value[1], self._replay))], summary=False)
                if self.blueprint
                else None
            )
            self.rec = self._open.enter_context(
                recording(
                    sink,
                    path=self.path,
                    blueprint=bp,
                    name=self.name if self.blueprint or per_pair else None,
                    application_id=pair_application_id(self.name) if per_pair else None,
                )
            )
            rate = self.sink.get("rate") or (BATCH_RATE if per_pair else None)
            batch = (
                {
                    "min_motion": BATCH_MIN_MOTION,
                    "max_points": BATCH_MAX_POINTS,
                    "image_scale": BATCH_IMAGE_SCALE,
                    "force_axes": False,
                    "lean": True,
                    "prefix": pair_prefix(pair_group(self.name)),
                }
                if per_pair
                else {}
            )
            self.logger = PairLogger(self.rec, self.name, rate=rate, **batch)
        super().done(stage, value, **ctx)
        if stage in ("library", "metrics") and self.blueprint and self.rec is not None:
            # the library's views (scores, table, fusion plots) join the layout now that they exist, and
            # the eyes frame what was logged (the lattice, the robot over the replay)
            self.rec.send_blueprint(run_blueprint([(self.name, self.logger.has)], summary=False))

    def close(self) -> None:
        self._open.close()
        self.rec = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def rerun_hooks(sink: dict | None, **options):
    """``with rerun_hooks(sink) as hooks:`` the :class:`RerunHooks` of ``sink`` (closed on leaving the
    block, whatever happens in it), or None where there is no sink (``--no-rerun``)."""
    return RerunHooks(sink, **options) if sink else contextlib.nullcontext(None)
