"""The stages of one pair logged into a Rerun recording (:class:`PairLogger`).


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
    P/metrics                        the pair's summary row (markdown)
    run/summary                      the batch summary table (markdown)

A batch's pair (``lean``) has fewer entities (each chunk costs ~1.5 kB of the file beside its data):
a camera's pose, pinhole, image, tags and projected keypoints all at ``.../camera``; the
demonstration's path, frames and stiffness at ``P/world/demo``; the transported labels and frames at
``P/world/transported``; the simulated scene's primitives at ``P/world/sim/{fixed,moving}``
(:mod:`ptcore.viz.mujoco_compact`).

Time-varying entities use one timeline, ``time`` (seconds from the start of the skill): the
labels at their stamps, the replay at its simulated time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
    _subsample,
)
from ptcore.viz.sinks import pair_prefix

# Hz of a batch pair's replay on the timeline (the robot's poses, contacts, the plots; the paths keep
# every sample): well below the policy rate (100 Hz) keeps a batch of many pairs small and quick to load
BATCH_RATE = 10.0
BATCH_MIN_MOTION = (
    1e-3  # m: a batch pair's body pose is logged when it moved (ptcore.viz.mujoco_scene.log_replay_states)
)
BATCH_CONTROL_RATE = 5.0  # Hz of a batch pair's attractor, spring and stiffness ellipsoid
BATCH_MAX_POINTS = 2000  # points of each scene's cloud in a batch pair
# a batch pair's parts logged at their parent entity, in one chunk (each chunk costs ~1.5 kB of the file)
_LEAN_MERGED = ("demo/path", "demo/frames", "demo/stiffness", "transported/labels", "transported/frames")
BATCH_IMAGE_SCALE = 0.5  # of a batch pair's camera pictures; its force plot shows the norm only (no x, y, z)


class PairLogger:
    """Logs the stages of :func:`ptcore.pipeline.generalize` for one pair into ``rec`` under ``prefix``.

    Used as the ``logger`` argument of ``generalize``; every method is called once, in order.
    ``has`` records what was logged (cameras, clouds, replay) for the blueprint.
    """

    def __init__(
        self,
        rec,
        name: str,
        max_points: int = 20000,
        n_markers: int = 16,
        rate: float | None = None,
        min_motion: float | None = None,
        prefix: str | None = None,
        image_scale: float = 1.0,
        force_axes: bool = True,
        lean: bool = False,
    ):
        import rerun as rr

        self.rr = rr
        self.min_motion = min_motion  # m: the robot's poses only where they moved (None: every tick)
        self.image_scale = image_scale  # of the camera pictures (their pixel coordinates scale with them)
        self.force_axes = force_axes  # the contact force's x, y, z beside its norm
        self.lean = lean  # a batch's pair: no demonstration marker on the timeline, no spring line, JPEG 75
        self.rate = rate  # Hz of the replay on the timeline: poses, plots (None: every sample, the poses at 100 Hz)
        self.rec = rec
        self.name = name
        self.prefix = prefix or pair_prefix(name)  # a batch's pair: its group's prefix (pair_group)
        self.max_points = max_points
        self.n_markers = n_markers
        self.has: dict[str, bool] = {}
        self._scale = 0.1
        rec.log(f"{self.prefix}/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def _log(self, path: str, *archetypes, static: bool = True):
        self.rec.log(f"{self.prefix}/{path}", *archetypes, static=static)

    # ---- stage 1: the two episodes and their keypoints
    def ingest(self, role: str, ingested) -> None:
        rr = self.rr
        ep, kp = ingested.episode, ingested.keypoints
        rgb = SOURCE_RGB if role == "source" else TARGET_RGB
        base = f"world/{role}"
        self._log(
            f"{base}/keypoints",
            rr.Points3D(
                kp.points,
                colors=rgb,
                radii=_marker_radius(kp.points),
                labels=[str(i) for i in kp.ids],
                show_labels=False,
            ),
        )
        if ep.point_clouds:
            pts = np.concatenate(
                [pc.points for pc in ep.point_clouds if pc.frame_id in ("base", "", None)] or [np.zeros((0, 3))]
            )
            if len(pts):
                idx = (
                    np.random.default_rng(0).choice(len(pts), self.max_points, replace=False)
                    if len(pts) > self.max_points
                    else slice(None)
                )
                shade = (np.array(rgb) * 0.55 + 90).astype(np.uint8)
                self._log(f"{base}/points", rr.Points3D(pts[idx], colors=shade, radii=0.0015))
                self.has[f"{role}_points"] = True
        cams = [c for c in ep.cameras if c.color is not None]
        if cams:
            cam = cams[0]
            image, sc = cam.color, float(self.image_scale)
            if sc != 1.0:  # a batch's smaller picture: pixel coordinates (K, tags, keypoints) scale with it
                import cv2

                image = cv2.resize(
                    image,
                    (max(1, round(image.shape[1] * sc)), max(1, round(image.shape[0] * sc))),
                    interpolation=cv2.INTER_AREA,
                )
            H, W = image.shape[:2]
            K = None if cam.K is None else np.diag([sc, sc, 1.0]) @ np.asarray(cam.K, float)
            parts: list[tuple[str, object]] = []  # (entity under the camera, archetype)
            if cam.T_base_camera is not None:
                T = np.asarray(cam.T_base_camera, float)
                parts.append(("", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])))
            if K is not None:  # RDF: the Pinhole's default camera axes
                parts.append(("", rr.Pinhole(image_from_camera=K, resolution=[W, H], image_plane_distance=0.05)))
            parts.append(("/image", rr.Image(image).compress(jpeg_quality=75 if self.lean else 85)))
            corners = (kp.extra or {}).get("corners_px") or {}
            strips, labels = [], []
            for tag, per_frame in corners.items():
                if per_frame:
                    c = np.asarray(per_frame[0], float).reshape(-1, 2) * sc
                    strips.append(np.vstack([c, c[:1]]))
                    labels.append(f"tag {tag}")
            if strips:
                parts.append(("/tags", rr.LineStrips2D(strips, colors=(255, 40, 40), radii=1.5, labels=labels)))
            if cam.K is not None and cam.T_base_camera is not None:
                T = np.linalg.inv(np.asarray(cam.T_base_camera, float))
                pc = kp.points @ T[:3, :3].T + T[:3, 3]
                front = pc[:, 2] > 1e-6
                if front.any():
                    uv = pc[front] @ K.T
                    uv = uv[:, :2] / uv[:, 2:3]
                    parts.append(("/keypoints", rr.Points2D(uv, colors=rgb, radii=3.0)))
            self._log_camera(f"{base}/camera", parts)
            self.has[f"{role}_camera"] = True

    def _log_camera(self, path: str, parts: list) -> None:
        """A camera's pose and pinhole at ``path``, its picture, tag outlines and projected keypoints
        under it (``/image``, ``/tags``, ``/keypoints``); a batch's pair (``lean``) all of them at
        ``path``, in one call: one chunk, not four (each chunk costs ~1.5 kB of the file beside its data)."""
        if self.lean:
            self._log(path, *[a for _, a in parts])
            return
        by_path: dict[str, list] = {}
        for sub, arch in parts:
            by_path.setdefault(sub, []).append(arch)
        for sub, archs in by_path.items():
            self._log(path + sub, *archs)

    # ---- stage 2: the fitted map
    def fit(self, tp, source, target) -> None:
        rr = self.rr
        S, T = source.points, target.points
        both = np.vstack([S, T])
        self._scale = max(float(np.ptp(both, axis=0).max()), 0.05)
        self.has["look"] = [*map(float, 0.5 * (both.min(0) + both.max(0))), self._scale]
        self._log(
            "world/correspondences", rr.LineStrips3D(np.stack([S, T], axis=1), colors=(200, 200, 200), radii=0.001)
        )
        self._tp = tp
        self._S = S
        self._source_ids = [str(i) for i in source.ids]
        self._lines = None

    def _deformation(self, tp, extra_points: np.ndarray) -> None:
        rr = self.rr
        lines = self._lines = _lattice(np.vstack([self._S, extra_points]), n=5)
        flat = np.concatenate(lines)
        mapped, std = tp.predict(flat, return_std=True)
        n = len(lines[0])
        mapped = mapped.reshape(len(lines), n, 3)
        line_std = np.linalg.norm(std, axis=1).reshape(len(lines), n).mean(1)
        # the source lattice's lines are straight: their two ends draw them
        self._log(
            "world/deformation/source",
            rr.LineStrips3D([ln[[0, -1]] for ln in lines], colors=(110, 110, 130, 90), radii=0.0005),
        )
        self._log("world/deformation/mapped", rr.LineStrips3D(list(mapped), colors=_colormap(line_std), radii=0.0008))
        # what the transport view frames: both keypoint sets, the lattice and its image, the paths
        box = np.vstack([self._S, extra_points, flat, mapped.reshape(-1, 3)])
        box = box[np.all(np.isfinite(box), axis=1)]
        if len(box):
            self.has["transport_box"] = [*map(float, box.min(0)), *map(float, box.max(0))]

    # ---- stage 3: the transported labels
    def _paths(self, demo, transported, std: np.ndarray) -> None:
        """The demonstrated and transported paths, the labels coloured by their std, their 2-sigma
        ellipsoids, orientation frames and stiffness under ``world/demo/...`` and ``world/transported/...``;
        a batch's pair (``lean``) the demonstration's path, frames and stiffness in ``world/demo`` and
        the transported labels and frames in ``world/transported``, one call each (a chunk each, not five)."""
        rr = self.rr
        X, Y = demo.positions, transported.positions
        parts: list[tuple[str, object]] = [
            ("demo/path", rr.LineStrips3D([X], colors=DEMO_RGB, radii=0.0015)),
            ("transported/path", rr.LineStrips3D([Y], colors=TARGET_RGB, radii=0.0015)),
        ]
        vmax = max(float(std.max()) if len(std) else 0.0, 1e-9)
        parts.append(("transported/labels", rr.Points3D(Y, colors=_colormap(std, vmax), radii=0.002 + 0.5 * std)))
        idx = _subsample(len(X), self.n_markers)
        half = np.maximum(2.0 * transported.position_std[idx], 1e-4)
        parts.append(
            (
                "transported/uncertainty",
                rr.Ellipsoids3D(centers=Y[idx], half_sizes=half, colors=(244, 160, 0, 60), fill_mode="solid"),
            )
        )
        length = 0.12 * self._scale
        for who, ep in (("demo", demo), ("transported", transported)):
            P = ep.positions[idx]
            if ep.orientations is not None:
                o, v, c = _frames(P, ep.orientations[idx], length)
                parts.append((f"{who}/frames", rr.Arrows3D(origins=o, vectors=v, colors=c, radii=0.0008)))
            if ep.stiffness is not None:
                hs, q = _ellipsoids(ep.stiffness[idx], 0.25 * length)
                parts.append(
                    (
                        f"{who}/stiffness",
                        rr.Ellipsoids3D(
                            centers=P, half_sizes=hs, quaternions=q, colors=(171, 71, 188), line_radii=0.0005
                        ),
                    )
                )
        by_path: dict[str, list] = {}
        for path, arch in parts:
            # the replay tab shows the transported path and uncertainty (replay_blueprint): their own
            # entities; one entity holds one archetype of a kind: the transported stiffness keeps its own
            merged = self.lean and path in _LEAN_MERGED
            by_path.setdefault(path.split("/")[0] if merged else path, []).append(arch)
        for path, archs in by_path.items():
            self._log(f"world/{path}", *archs)

    def transport(self, demo, transported, out, tp) -> None:
        rr = self.rr
        X, Y = demo.positions, transported.positions
        std = np.linalg.norm(transported.position_std, axis=1)
        self._deformation(tp, X)
        self._paths(demo, transported, std)
        t = np.asarray(transported.stamps, float)
        tl = rr.TimeColumn("time", duration=t)
        self.rec.send_columns(
            f"{self.prefix}/world/transported/ee",
            indexes=[tl],
            columns=rr.Points3D.columns(positions=Y, radii=np.full(len(Y), 0.006)),
        )
        if not self.lean:
            self.rec.send_columns(
                f"{self.prefix}/world/demo/ee",
                indexes=[tl],
                columns=rr.Points3D.columns(positions=X, radii=np.full(len(X), 0.005)),
            )
        self.rec.send_columns(
            f"{self.prefix}/plots/std/position", indexes=[tl], columns=rr.Scalars.columns(scalars=std)
        )
        self.rec.send_columns(
            f"{self.prefix}/plots/det_J", indexes=[tl], columns=rr.Scalars.columns(scalars=out.jacobian_det)
        )
        far = getattr(out, "far_from_keypoints", None)
        if far is not None and np.any(far):
            # labels far beyond the keypoints' extent, where only gamma moves them: the rotation shift as label
            shift = (
                np.asarray(out.affine_shift, float)[far] if out.affine_shift is not None else np.zeros(int(far.sum()))
            )
            self._log("world/transported/far_labels", rr.Points3D(Y[far], colors=(229, 57, 53), radii=0.004))
            # one label, at the current time's label only (a label per point piles into one unreadable stack)
            shown = far.copy()
            shown[far] = shift > 0.01
            text = [f"gamma shift {v * 100:.1f} cm" for v in shift[shift > 0.01]]
            if text:
                self.rec.send_columns(
                    f"{self.prefix}/world/transported/far_label",
                    indexes=[tl],
                    columns=rr.Points3D.columns(
                        positions=Y[shown],
                        labels=text,
                        radii=np.full(len(text), 0.006),
                        colors=np.tile((229, 57, 53), (len(text), 1)),
                    ).partition(shown.astype(int)),
                )
            self.rec.send_columns(
                f"{self.prefix}/plots/std/far_from_keypoints",
                indexes=[tl],
                columns=rr.Scalars.columns(scalars=np.asarray(far, float)),
            )
            self.has["far_labels"] = True
        if transported.velocity_var is not None:
            self.rec.send_columns(
                f"{self.prefix}/plots/std/velocity",
                indexes=[tl],
                columns=rr.Scalars.columns(scalars=np.sqrt(transported.velocity_var.sum(1))),
            )

    # ---- stage 4: the replay
    def replay(
        self,
        metrics: dict,
        traj: dict,
        scene: str | None = None,
        scene_params: dict | None = None,
        scene_motion: dict | None = None,
    ) -> None:
        """The replayed path, force and uncertainty series; with ``scene`` and the recorded model state
        (``traj["qpos"]``) the simulated robot, tool and objects moving on the same time line; a moving
        scene's keypoint stream and map updates (:meth:`stream`)."""
        rr = self.rr
        if not traj or "positions" not in traj or not len(traj["positions"]):
            return
        P = np.asarray(traj["positions"], float)
        t = np.asarray(traj["t"], float)
        keep = _peaks(t, np.zeros(len(t)), self.rate)  # at the recording's rate
        self._log("world/replay/path", rr.LineStrips3D([P[keep]], colors=REPLAY_RGB, radii=0.002))
        self.rec.send_columns(
            f"{self.prefix}/world/replay/ee",
            indexes=[rr.TimeColumn("time", duration=t[keep])],
            columns=rr.Points3D.columns(positions=P[keep], radii=np.full(len(keep), 0.007)),
        )
        if "uncertainty" in traj and len(traj["uncertainty"]) == len(t):
            u = np.asarray(traj["uncertainty"], float)
            keep = _peaks(t, u, self.rate)
            self.rec.send_columns(
                f"{self.prefix}/replay/uncertainty",
                indexes=[rr.TimeColumn("time", duration=t[keep])],
                columns=rr.Scalars.columns(scalars=u[keep]),
            )
        F = traj.get("forces")
        if F is not None and len(F):
            F = np.asarray(F, float)
            ft = np.asarray(traj.get("force_t", t), float)[: len(F)]
            Fn = np.linalg.norm(F, axis=1) if F.ndim == 2 else F
            keep = _peaks(ft, Fn, self.rate)  # each bin's largest force: a contact spike stays visible
            tf = rr.TimeColumn("time", duration=ft[keep])
            self.rec.send_columns(
                f"{self.prefix}/replay/force/norm", indexes=[tf], columns=rr.Scalars.columns(scalars=Fn[keep])
            )
            if F.ndim == 2 and self.force_axes:
                for k, axis in enumerate("xyz"[: F.shape[1]]):
                    self.rec.send_columns(
                        f"{self.prefix}/replay/force/{axis}",
                        indexes=[tf],
                        columns=rr.Scalars.columns(scalars=F[keep, k]),
                    )
        self.has["replay"] = True
        if scene is not None and len(traj.get("qpos", ())):
            from ptcore.sim.replay import task_model
            from ptcore.viz.mujoco_scene import log_replay_scene, scene_bounds

            model, _, _ = task_model(scene, scene_params, scene_motion=scene_motion)
            log_replay_scene(
                self.rec,
                model,
                traj,
                f"{self.prefix}/world/sim",
                rate=self.rate,
                min_motion=self.min_motion,
                control_rate=BATCH_CONTROL_RATE if self.min_motion else None,
                spring=not self.lean,
                compact=self.lean,
            )
            self.has["sim"] = True
            lo, hi = scene_bounds(
                model, traj["qpos"], mocap_pos=traj.get("mocap_pos"), mocap_quat=traj.get("mocap_quat")
            )
            lo, hi = np.minimum(lo, P.min(0)), np.maximum(hi, P.max(0))
            self.has["scene_box"] = [*map(float, lo), *map(float, hi)]
        if traj.get("keypoint_t") is not None and len(traj["keypoint_t"]):
            self.stream(traj)

    def stream(self, traj: dict, max_lattices: int = 100, min_change: float = 5e-4) -> None:
        """The observed keypoints at their frames' times, and at the map updates whose keypoints moved
        by more than ``min_change`` m from the last lattice drawn (at most ``max_lattices``) the
        lattice of the transport view under the pair's map warm-refitted to that frame's keypoints
        (:meth:`ptcore.PolicyTransport.refit`, as the online policy refits it; the blend between two
        maps is not drawn)."""
        rr = self.rr
        t = np.asarray(traj["keypoint_t"], float)
        K = np.asarray(traj["keypoints"], float)
        n = K.shape[1]
        self.rec.send_columns(
            f"{self.prefix}/world/stream/keypoints",
            indexes=[rr.TimeColumn("time", duration=t)],
            columns=rr.Points3D.columns(
                positions=K.reshape(-1, 3),
                radii=np.full(len(t) * n, 0.003),
                colors=np.tile(TARGET_RGB, (len(t) * n, 1)),
            ).partition(np.full(len(t), n)),
        )
        self.has["stream"] = True
        updates = np.asarray(traj.get("map_update_t", ()), float)
        tp = getattr(self, "_tp", None)
        if not len(updates) or tp is None or self._lines is None or "keypoint_ids" not in traj:
            return
        index = {str(i): k for k, i in enumerate(traj["keypoint_ids"])}
        if any(i not in index for i in self._source_ids):
            return
        order = [index[i] for i in self._source_ids]
        flat = np.concatenate(self._lines)
        m = len(self._lines[0])
        last, drawn = None, 0
        for tu in updates:
            frame = int(np.clip(np.searchsorted(t, tu + 1e-9) - 1, 0, len(t) - 1))
            target = K[frame][order]
            if drawn >= max_lattices or (last is not None and np.abs(target - last).max() <= min_change):
                continue
            last, drawn = target, drawn + 1
            try:
                fit = tp.copy().refit(target)
            except ValueError:  # a map method without a warm refit: no online lattice
                break
            mapped = fit.predict(flat)
            self.rec.set_time("time", duration=float(tu))
            # one colour (the one-shot's lattice beside it is coloured by the map's std)
            self.rec.log(
                f"{self.prefix}/world/deformation/online",
                rr.LineStrips3D(list(mapped.reshape(len(self._lines), m, 3)), colors=ONLINE_RGB, radii=0.0008),
            )
        self.rec.reset_time()
        self.has["online_lattice"] = True

    # ---- a library of demonstrations: the ranking and, fused, where the sources disagree
    def library(self, ranking, transports: dict | None = None, fusion=None) -> None:
        """Per candidate (rank order): its scores as bar charts (``library/scores/<name>``, x = rank) and
        a table with the reason (``library/table``); every fitted candidate's transported path in the
        3-D view (``world/library/rank_<r>``) coloured by rank, the selected one red and thicker. With
        ``fusion``: the fused path coloured by the sources' disagreement (``world/library/fused``)
        and, on the time line, the disagreement, the fused std and each source's weight (``plots/fusion``);
        with its fitted policy (not when the replay came from the cache) the policy's normalised
        uncertainty and label velocity std along the fused path (``world/library/fused/policy_uncertainty``,
        ``plots/fusion/policy_uncertainty``, ``plots/fusion/policy_label_std``)."""
        rr = self.rr
        cands = list(ranking.candidates)
        ranks = np.array([c.rank for c in cands], float)
        width = 0.8 / len(SCORE_BARS)  # grouped bars: one group per candidate, one bar per score part
        for j, (name, rgb) in enumerate(SCORE_BARS):
            vals = np.array([np.nan if getattr(c, name) is None else float(getattr(c, name)) for c in cands])
            x = ranks + (j - (len(SCORE_BARS) - 1) / 2) * width
            self._log(
                f"library/scores/{name}",
                rr.BarChart(np.nan_to_num(vals), abscissa=x, color=rgb, widths=np.full(len(x), 0.9 * width)),
            )
        head = (
            "| rank | source | score | keypoint rmse | position std | displacement std | det J > 0 "
            "| gamma residual | why |\n"
        )
        rows = "".join(
            f"| {c.rank} | {_cell(c.name)} | {_cell(c.score)} | {_cell(c.keypoint_rmse)} | {_cell(c.position_std)} | "
            f"{_cell(c.displacement_std)} | {_cell(c.det_positive_fraction)} | {_cell(c.affine_rmse)} "
            f"| {_cell(c.reason)} |\n"
            for c in cands
        )
        text = (
            f"**{self.name}**: {len(cands)} sources ranked, {ranking.top_k} fitted in full\n\n"
            f"{head}|{'---|' * 9}\n{rows}"
        )
        self._log("library/table", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN))
        transports = transports if transports is not None else getattr(ranking, "transports", {})
        fitted = [c for c in cands if c.index in transports]
        n = max(len(fitted), 1)
        from matplotlib import colormaps

        for c in fitted:
            path = np.asarray(transports[c.index][1].positions, float)
            if path.ndim != 2 or path.shape[1] != 3:
                continue
            best = c.rank == 1
            rgb = SELECTED_RGB if best else tuple(int(255 * v) for v in colormaps["cool"]((c.rank - 1) / n)[:3])
            self._log(
                f"world/library/rank_{c.rank}",
                rr.LineStrips3D(
                    [path],
                    colors=rgb,
                    radii=0.003 if best else 0.0012,
                    labels=[f"{c.rank}. {Path(c.name).stem}" + (" (selected)" if best else "")],
                    show_labels=best,
                ),
            )
        self.has["library"] = True
        if fusion is None or fusion.positions.shape[1] != 3:
            return
        X = np.asarray(fusion.positions, float)
        dis = np.linalg.norm(fusion.disagreement, axis=1)
        vmax = max(float(dis.max()), 1e-9)
        self._log("world/library/fused/path", rr.LineStrips3D([X], colors=FUSED_RGB, radii=0.002, labels=["fused"]))
        self._log(
            "world/library/fused/disagreement", rr.Points3D(X, colors=_colormap(dis, vmax), radii=0.002 + 0.5 * dis)
        )
        t = fusion.phases * (fusion.duration or 1.0)
        tl = rr.TimeColumn("time", duration=t)
        self.rec.send_columns(
            f"{self.prefix}/plots/fusion/disagreement", indexes=[tl], columns=rr.Scalars.columns(scalars=dis)
        )
        self.rec.send_columns(
            f"{self.prefix}/plots/fusion/std",
            indexes=[tl],
            columns=rr.Scalars.columns(scalars=np.linalg.norm(fusion.position_std, axis=1)),
        )
        for r, w in enumerate(fusion.weights, 1):
            self.rec.send_columns(
                f"{self.prefix}/plots/fusion/weight/rank_{r}", indexes=[tl], columns=rr.Scalars.columns(scalars=w)
            )
        if fusion.policy is not None:  # the fused policy's own uncertainty along the fused path
            out = fusion.policy.predict(X, fusion.phases)
            u = np.asarray(out.uncertainty, float)
            self._log(
                "world/library/fused/policy_uncertainty",
                rr.Points3D(X, colors=_colormap(u, 1.0), radii=0.0015 + 0.01 * u),
            )
            self.rec.send_columns(
                f"{self.prefix}/plots/fusion/policy_uncertainty", indexes=[tl], columns=rr.Scalars.columns(scalars=u)
            )
            self.rec.send_columns(
                f"{self.prefix}/plots/fusion/policy_label_std",
                indexes=[tl],
                columns=rr.Scalars.columns(scalars=np.sqrt(np.asarray(out.label_var).sum(1))),
            )
        self.has["fusion"] = True

    def metrics(self, metrics: dict) -> None:
        rows = "\n".join(f"| {k} | {_cell(v)} |" for k, v in metrics.items() if k not in ("demo", "scene", "output"))
        text = f"## {self.name}\n\n| metric | value |\n|---|---|\n{rows}\n"
        self._log("metrics", self.rr.TextDocument(text, media_type=self.rr.MediaType.MARKDOWN))
