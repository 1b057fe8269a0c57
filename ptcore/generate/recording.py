"""The Rerun recording of a generation run (``DATASET/generate.rrd``): a sample of episodes with their camera
streams, and every drawn scene as points."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ptcore.viz.rerun_log import recording

__all__ = ["RerunSample"]


class RerunSample:
    """The run's Rerun recording: a few episodes with their camera streams, and every drawn scene as
    points (its target keypoints' centres per object, coloured by outcome; the ranged scene parameters
    as a plot per parameter)."""

    COLORS = {"success": (40, 180, 60), "failure": (220, 40, 40), "gated": (240, 160, 0), "rejected": (120, 120, 120)}

    def __init__(self, path: Path | None, episodes: int, dist):
        """path: the .rrd to write (None: none); episodes: how many to keep; dist: the task's scene distribution."""
        self.path = path
        self.k = int(episodes)
        self.episodes, self.scenes = [], []
        self.dist = dist

    def add(self, o: dict, ep) -> None:
        if self.path is None:
            return
        self.scenes.append((o["status"], o.get("scene_params"), o.get("index")))
        if ep is not None and len(self.episodes) < self.k:
            # only what save() logs: the depth, states and actions (~70 % of an episode at 84 x 84) would
            # stay in memory for the whole run
            self.episodes.append(
                replace(ep, depth={}, actions={}, states=None, low_dim={"eef_pos": ep.low_dim["eef_pos"]})
            )

    def save(self):
        if self.path is None or not self.scenes:
            return None
        import rerun as rr  # optional heavy dependency: only when a recording is asked for

        with recording({"mode": "save", "path": str(self.path)}, name="pt generate") as rec:
            drawn = [s for s in self.scenes if isinstance(s[1], dict)]
            keys, pts = self.dist.points([s[1] for s in drawn]) if self.dist.ranges and drawn else ([], None)
            colors = np.array([self.COLORS.get(s[0], (0, 0, 0)) for s in drawn], np.uint8)
            if len(keys) >= 2:
                xyz = pts[:, :3] if len(keys) >= 3 else np.column_stack([pts, np.zeros(len(pts))])
                rec.log(
                    "scene_distribution/points",
                    rr.Points3D(
                        xyz,
                        colors=colors,
                        radii=0.004 * np.ptp(xyz, axis=0).max() if np.ptp(xyz) > 0 else 0.004,
                        labels=[f"{s[2]} {s[0]}" for s in drawn],
                    ),
                    static=True,
                )
                rec.log("scene_distribution/axes", rr.TextDocument("axes: " + ", ".join(keys[:3])), static=True)
            for ep in self.episodes:
                base = f"episodes/{ep.index:06d}"
                rec.log(
                    f"{base}/info",
                    rr.TextDocument(
                        f"seed {ep.seed}, {'success' if ep.success else ep.failure_reason}, "
                        f"source {Path(ep.source).name}"
                    ),
                    static=True,
                )
                for k, t in enumerate(ep.timestamps):
                    rec.set_time("episode_time", duration=float(t))
                    for cam, frames in ep.images.items():
                        rec.log(f"{base}/{cam}", rr.Image(frames[k]))
                    rec.log(f"{base}/eef", rr.Points3D(ep.low_dim["eef_pos"][k : k + 1]))
                    rec.log(f"{base}/label_std", rr.Scalars(float(ep.label_std[k])))
        return str(self.path)
