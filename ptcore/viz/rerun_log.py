"""Rerun recordings of generalisation runs: every stage of a pair, one recording per run.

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

import contextlib
import os
import shutil
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np

APP_ID = "policy-transport"

# A file sink that fails (a full disk) is reported once, by the output guard naming the .rrd
# (close_recording); Rerun's own log lines about it would repeat it in three more lines. Set before
# rerun is first imported (its logger reads RUST_LOG then); a RUST_LOG of the user's own is kept.
os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd=off,re_sdk::recording_stream=off")

__all__ = [
    "APP_ID",
    "RerunSink",
    "check_sink",
    "recording",
    "open_recording",
    "close_recording",
    "PairLogger",
    "LoggerHooks",
    "RerunHooks",
    "pair_prefix",
    "expected_has",
    "pair_blueprint",
    "run_blueprint",
    "index_blueprint",
    "finish_batch",
    "pair_application_id",
    "pair_group",
    "group_has",
    "log_summary",
    "merge_recordings",
    "rerun_executable",
    "screenshot",
]

SOURCE_RGB = (66, 133, 244)  # demonstration scene
TARGET_RGB = (244, 160, 0)  # new scene
DEMO_RGB = (120, 144, 156)
REPLAY_RGB = (52, 168, 83)
SELECTED_RGB = (229, 57, 53)  # the library's rank-1 source
FUSED_RGB = (255, 255, 255)
# the library's score components, as bar series (the score is their sum)
SCORE_BARS = (
    ("score", (158, 158, 158)),
    ("keypoint_rmse", (66, 133, 244)),
    ("position_std", (244, 160, 0)),
    ("displacement_std", (171, 71, 188)),
    ("affine_rmse", (0, 172, 193)),
)
ONLINE_RGB = (229, 57, 53)  # the online policy's map
# Hz of a batch pair's replay on the timeline (the robot's poses, contacts, the plots; the paths keep
# every sample): well below the policy rate (100 Hz) keeps a batch of many pairs small and quick to load
BATCH_RATE = 10.0
BATCH_MIN_MOTION = (
    1e-3  # m: a batch pair's body pose is logged when it moved (ptcore.viz.mujoco_scene.log_replay_states)
)
BATCH_CONTROL_RATE = 5.0  # Hz of a batch pair's attractor, spring and stiffness ellipsoid
BATCH_MAX_POINTS = 2000  # points of each scene's cloud in a batch pair
BATCH_IMAGE_SCALE = 0.5  # of a batch pair's camera pictures; its force plot shows the norm only (no x, y, z)


class RerunSink(dict):
    """Where a recording goes, as a plain dict (it travels to Prefect/Dask tasks):
    ``{"mode": "save", "path": ...}`` | ``{"mode": "spawn"}`` | ``{"mode": "connect", "url": ...}``,
    plus ``recording_id``."""

    @classmethod
    def from_args(
        cls,
        path=None,
        spawn: bool = False,
        connect: str | None = None,
        recording_id: str | None = None,
        rate: float | None = None,
    ):
        rid = recording_id or str(uuid.uuid4())
        extra = {} if rate is None else {"rate": float(rate)}
        if connect:
            return cls(mode="connect", url=connect, recording_id=rid, **extra)
        if spawn:
            return cls(mode="spawn", recording_id=rid, **extra)
        if path:
            return cls(mode="save", path=str(path), recording_id=rid, **extra)
        return None


def check_sink(sink: dict | None) -> None:
    """Refuse, in one line and before any work, a sink that would silently drop the data:
    ``spawn`` with no viewer executable, ``connect`` with nothing listening at the address."""
    if not sink:
        return
    mode = sink.get("mode", "save")
    if mode == "spawn" and shutil.which("rerun") is None:  # what rr.spawn looks for
        raise ValueError(
            "--spawn: no Rerun viewer on PATH (the `rerun` command of rerun-sdk); "
            "write a file with --rerun FILE.rrd and open it with pt view"
        )
    if mode == "connect":
        import socket
        from urllib.parse import urlsplit

        url = sink.get("url") or "rerun+http://127.0.0.1:9876/proxy"
        parts = urlsplit(url)
        host, port = parts.hostname or "127.0.0.1", parts.port or 9876
        try:
            socket.create_connection((host, port), timeout=2.0).close()
        except OSError as exc:
            raise ValueError(
                f"--connect {url}: no Rerun viewer listening at {host}:{port} ({exc.strerror or exc}); "
                "start one with `rerun` or write a file with --rerun FILE.rrd"
            ) from None


# a file recording streams into a temporary file beside its target and is renamed when closed
_FILE_TARGETS: dict[int, tuple[Path, Path]] = {}


def open_recording(
    sink: dict,
    path: str | os.PathLike | None = None,
    blueprint=None,
    name: str | None = None,
    application_id: str | None = None,
):
    """A ``rr.RecordingStream`` for ``sink`` (``path`` overrides the sink's file, e.g. a part file);
    ``application_id`` (default :data:`APP_ID`) picks the blueprint it shares (one per application).

    A file recording is written to a temporary file beside its target: :func:`close_recording`
    renames it into place (``keep=False`` discards it), so an interrupted run leaves no partial ``.rrd``.
    """
    import rerun as rr

    from ptcore.io import OutputGuard

    rec = rr.RecordingStream(application_id or APP_ID, recording_id=sink.get("recording_id"))
    mode = sink.get("mode", "save")
    if mode == "save" or path is not None:
        target = Path(path if path is not None else sink["path"])
        writer = OutputGuard(overwrite=True).file(target, suffix=".rrd")
        tmp = writer.__enter__()
        try:
            rec.save(str(tmp), default_blueprint=blueprint)
        except Exception as exc:  # e.g. "Failed to encode LogMsg: ... No space left on device"
            writer.__exit__(type(exc), exc, exc.__traceback__)  # the guard's one line where it has one
            raise
        _FILE_TARGETS[id(rec)] = (writer, target)
    elif mode == "spawn":
        rec.spawn(default_blueprint=blueprint)
    elif mode == "connect":
        rec.connect_grpc(sink.get("url") or None, default_blueprint=blueprint)
    else:
        raise ValueError(f"rerun sink: mode {mode!r} is not one of save, spawn, connect")
    if name:
        rec.send_recording_name(name)
    return rec


def close_recording(rec, keep: bool = True) -> None:
    """Finish ``rec``; a file recording is renamed into place (``keep``) or removed.

    A file sink that failed (Rerun's ``File-writer thread shut down prematurely`` on a full disk)
    is the output guard's one-line error naming the ``.rrd``, and its temporary file is removed."""
    from ptcore.io import Discard

    writer, _ = _FILE_TARGETS.pop(id(rec), (None, None))
    try:
        rec.flush()
        rec.disconnect()  # finishes the file sink (footer)
    except Exception as exc:
        if writer is None:
            raise
        writer.__exit__(type(exc), exc, exc.__traceback__)  # raises the guard's error where it has one
        raise
    if writer is not None:
        if keep:
            writer.__exit__(None, None, None)
        else:
            writer.__exit__(Discard, Discard("discarded"), None)


@contextlib.contextmanager
def recording(
    sink: dict | None,
    path: str | os.PathLike | None = None,
    blueprint=None,
    name: str | None = None,
    application_id: str | None = None,
):
    """The one recording lifecycle: open for ``sink`` (None: yields None), always flushed and closed;
    a file recording appears under its name only when the block ends without an exception."""
    if not sink:
        yield None
        return
    rec = open_recording(sink, path=path, blueprint=blueprint, name=name, application_id=application_id)
    ok = False
    try:
        yield rec
        ok = True
    finally:
        close_recording(rec, keep=ok)


def pair_group(name: str) -> str:
    """The group of pair ``name`` (``<demo label>/<scene>`` -> ``<demo label>``: its task's demonstration)."""
    return str(name).rsplit("/", 1)[0] if "/" in str(name) else str(name)


def pair_application_id(name: str) -> str:
    """The application id of pair ``name``'s own recording in a batch: one per group
    (``policy-transport-<demo label>``). Rerun gives each application one blueprint, shared by its
    recordings: a batch logs each pair as its own recording under ``pairs/<group>``, so that one
    blueprint per group shows any of its pairs, picked in the viewer's sources panel."""
    import re

    # what Rerun accepts as an entry name
    return re.sub(r"[^A-Za-z0-9_-]+", "-", f"{APP_ID}-{pair_group(name)}").strip("-")


def pair_recording_id(run_id: str | None, name: str) -> str:
    """The recording id of pair ``name`` in the batch run ``run_id`` (the same for every rerun of that run)."""
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"{run_id or ''}/{name}"))


def pair_prefix(name: str) -> str:
    import rerun as rr

    return "pairs/" + "/".join(rr.escape_entity_path_part(p) for p in str(name).split("/") if p)


# ----------------------------------------------------------------------------- small helpers


def _colormap(values: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """(n,) non-negative -> (n, 3) uint8 viridis colours, 0 -> dark blue, vmax -> yellow."""
    from matplotlib import colormaps

    v = np.asarray(values, float)
    top = float(vmax if vmax is not None else (np.max(v) if v.size else 1.0))
    x = np.clip(v / top, 0.0, 1.0) if top > 0 else np.zeros_like(v)
    return (colormaps["viridis"](x)[:, :3] * 255).astype(np.uint8)


def _marker_radius(points: np.ndarray, largest: float = 0.006) -> float:
    """Sphere radius for keypoints: a quarter of the median nearest-neighbour spacing, at most ``largest``."""
    if len(points) < 2:
        return largest
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(points, k=2)
    return float(min(largest, max(0.25 * np.median(d[:, 1]), 5e-4)))


def _subsample(n: int, k: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int)) if n else np.zeros(0, int)


def _peaks(t: np.ndarray, values: np.ndarray, rate: float | None) -> np.ndarray:
    """Indices of one sample per 1/``rate`` s bin of the sorted times ``t``: the bin's largest
    ``values`` (so a short spike survives the thinning), plus the last sample. ``rate`` None or
    inf: every sample."""
    n = len(t)
    if rate is None or not np.isfinite(rate) or n == 0:
        return np.arange(n)
    bins = np.floor((np.asarray(t, float) - t[0]) * float(rate) + 1e-6).astype(np.int64)
    order = np.lexsort((-np.nan_to_num(np.asarray(values, float), nan=-np.inf), bins))
    first = order[np.r_[True, np.diff(bins[order]) > 0]]
    return np.unique(np.r_[first, n - 1])


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    from ptcore.rotations import matrix_to_quat

    return matrix_to_quat(R)


def _ellipsoids(K: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3, 3) SPD -> half sizes (M, 3) scaled so the largest axis overall is ``size``, quats xyzw (M, 4)."""
    w, V = np.linalg.eigh(0.5 * (K + np.swapaxes(K, 1, 2)))
    V[np.linalg.det(V) < 0, :, 2] *= -1  # eigenvectors as a rotation (det +1)
    w = np.maximum(w, 0.0)
    top = w.max() if w.size and w.max() > 0 else 1.0
    return size * np.maximum(w / top, 0.05), _quat_from_matrix(V)


def _frames(positions: np.ndarray, quats: np.ndarray, length: float):
    from ptcore.rotations import quat_to_matrix

    R = quat_to_matrix(quats)
    origins = np.repeat(positions, 3, axis=0)
    vectors = np.concatenate([R[:, :, k : k + 1].transpose(0, 2, 1) for k in range(3)], axis=1).reshape(-1, 3) * length
    colors = np.tile(np.array([[230, 60, 60], [60, 200, 60], [60, 90, 230]], np.uint8), (len(positions), 1))
    return origins, vectors, colors


def _lattice(points: np.ndarray, n: int = 7, samples: int = 24, pad: float = 0.15) -> list[np.ndarray]:
    """Lines of a 3-D lattice filling the padded bounding box of ``points``; flat axes get fewer lines."""
    lo, hi = points.min(0), points.max(0)
    ext = hi - lo
    big = max(float(ext.max()), 1e-3)
    ext = np.maximum(ext, 0.05 * big)
    mid = 0.5 * (lo + hi)
    lo, hi = mid - (0.5 + pad) * ext, mid + (0.5 + pad) * ext
    counts = [int(np.clip(round(n * e / big), 2, n)) for e in ext]
    axes = [np.linspace(lo[k], hi[k], counts[k]) for k in range(3)]
    t = np.linspace(0.0, 1.0, samples)
    lines = []
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        for vb in axes[b]:
            for vc in axes[c]:
                seg = np.zeros((samples, 3))
                seg[:, a] = lo[a] + t * (hi[a] - lo[a])
                seg[:, b], seg[:, c] = vb, vc
                lines.append(seg)
    return lines


# ----------------------------------------------------------------------------- the pair logger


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
            camera = []  # pose and pinhole in one call: one chunk (each costs a few kB in the file)
            if cam.T_base_camera is not None:
                T = np.asarray(cam.T_base_camera, float)
                camera.append(rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            if K is not None:
                camera.append(
                    rr.Pinhole(
                        image_from_camera=K,
                        resolution=[W, H],
                        camera_xyz=rr.ViewCoordinates.RDF,
                        image_plane_distance=0.05,
                    )
                )
            if camera:
                self._log(f"{base}/camera", *camera)
            self._log(f"{base}/camera/image", rr.Image(image).compress(jpeg_quality=75 if self.lean else 85))
            corners = (kp.extra or {}).get("corners_px") or {}
            strips, labels = [], []
            for tag, per_frame in corners.items():
                if per_frame:
                    c = np.asarray(per_frame[0], float).reshape(-1, 2) * sc
                    strips.append(np.vstack([c, c[:1]]))
                    labels.append(f"tag {tag}")
            if strips:
                self._log(
                    f"{base}/camera/tags", rr.LineStrips2D(strips, colors=(255, 40, 40), radii=1.5, labels=labels)
                )
            if cam.K is not None and cam.T_base_camera is not None:
                T = np.linalg.inv(np.asarray(cam.T_base_camera, float))
                pc = kp.points @ T[:3, :3].T + T[:3, 3]
                front = pc[:, 2] > 1e-6
                if front.any():
                    uv = pc[front] @ K.T
                    uv = uv[:, :2] / uv[:, 2:3]
                    self._log(f"{base}/camera/keypoints", rr.Points2D(uv, colors=rgb, radii=3.0))
            self.has[f"{role}_camera"] = True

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
    def transport(self, demo, transported, out, tp) -> None:
        rr = self.rr
        X, Y = demo.positions, transported.positions
        std = np.linalg.norm(transported.position_std, axis=1)
        self._deformation(tp, X)
        self._log("world/demo/path", rr.LineStrips3D([X], colors=DEMO_RGB, radii=0.0015))
        self._log("world/transported/path", rr.LineStrips3D([Y], colors=TARGET_RGB, radii=0.0015))
        vmax = max(float(std.max()) if len(std) else 0.0, 1e-9)
        self._log("world/transported/labels", rr.Points3D(Y, colors=_colormap(std, vmax), radii=0.002 + 0.5 * std))
        idx = _subsample(len(X), self.n_markers)
        half = np.maximum(2.0 * transported.position_std[idx], 1e-4)
        self._log(
            "world/transported/uncertainty",
            rr.Ellipsoids3D(centers=Y[idx], half_sizes=half, colors=(244, 160, 0, 60), fill_mode="solid"),
        )
        length = 0.12 * self._scale
        for who, ep in (("demo", demo), ("transported", transported)):
            P = ep.positions[idx]
            if ep.orientations is not None:
                o, v, c = _frames(P, ep.orientations[idx], length)
                self._log(f"world/{who}/frames", rr.Arrows3D(origins=o, vectors=v, colors=c, radii=0.0008))
            if ep.stiffness is not None:
                hs, q = _ellipsoids(ep.stiffness[idx], 0.25 * length)
                self._log(
                    f"world/{who}/stiffness",
                    rr.Ellipsoids3D(centers=P, half_sizes=hs, quaternions=q, colors=(171, 71, 188), line_radii=0.0005),
                )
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
        head = "| rank | source | score | keypoint rmse | position std | displacement std | det J > 0 | gamma residual | why |\n"
        rows = "".join(
            f"| {c.rank} | {_cell(c.name)} | {_cell(c.score)} | {_cell(c.keypoint_rmse)} | {_cell(c.position_std)} | "
            f"{_cell(c.displacement_std)} | {_cell(c.det_positive_fraction)} | {_cell(c.affine_rmse)} | {_cell(c.reason)} |\n"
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


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v).replace("|", "\\|")


# ----------------------------------------------------------------------------- blueprints and runs


def expected_has(demo, scene, replay: bool) -> dict:
    """What a :class:`PairLogger` will record for two ingested episodes (to lay out views up front)."""
    has = {
        "source_camera": any(c.color is not None for c in demo.episode.cameras),
        "target_camera": any(c.color is not None for c in scene.episode.cameras),
        "replay": bool(replay),
    }
    pts = np.vstack([demo.keypoints.points.reshape(-1, 3), scene.keypoints.points.reshape(-1, 3)])
    if len(pts):
        has["look"] = [*map(float, 0.5 * (pts.min(0) + pts.max(0))), max(float(np.ptp(pts, axis=0).max()), 0.05)]
    return has


def pair_blueprint(name: str, has: dict | None = None):
    """The views of one pair: the 3-D transport view | cameras, uncertainty plots (one unit per
    axis), metrics. The eye frames ``has["transport_box"]`` (keypoints, lattice and paths), else
    ``has["look"]``; the replay's plots are on the replay tab (:func:`replay_blueprint`)."""
    import rerun.blueprint as rrb

    from ptcore.viz.mujoco_scene import framing_eye

    P = pair_prefix(name)
    every = has is None  # unknown: lay out every view

    def shown(key: str) -> bool:
        return every or bool(has.get(key))

    side, shares = [], []
    cams = [
        rrb.Spatial2DView(origin=f"{P}/world/{r}/camera", name=f"{'demo' if r == 'source' else 'scene'} camera")
        for r in ("source", "target")
        if shown(f"{r}_camera")
    ]
    if cams:
        side.append(rrb.Horizontal(*cams))
        shares.append(3)
    std = f"{P}/plots/std"
    side.append(
        rrb.Horizontal(
            rrb.TimeSeriesView(
                origin=std,
                contents=[f"+ {std}/position"],
                name="position std (m)",
                plot_legend=rrb.PlotLegend(visible=False),
            ),
            rrb.TimeSeriesView(
                origin=std,
                contents=[f"+ {std}/velocity"],
                name="velocity std (m/s)",
                plot_legend=rrb.PlotLegend(visible=False),
            ),
        )
    )
    plots = [rrb.TimeSeriesView(origin=f"{P}/plots/det_J", name="det J", plot_legend=rrb.PlotLegend(visible=False))]
    if every or has.get("far_labels"):  # a 0/1 flag: its own axis, not beside stds in metres
        plots.append(
            rrb.TimeSeriesView(
                origin=std,
                contents=[f"+ {std}/far_from_keypoints"],
                name="far from keypoints",
                axis_y=rrb.ScalarAxis(range=(-0.05, 1.05)),
                plot_legend=rrb.PlotLegend(visible=False),
            )
        )
    side.append(rrb.Horizontal(*plots))
    shares += [2, 2]
    if (has or {}).get("library"):  # only where a library was ranked (not for every pair of an unknown layout)
        side.append(
            rrb.Horizontal(
                rrb.BarChartView(
                    origin=f"{P}/library/scores",
                    plot_legend=rrb.PlotLegend(visible=False),
                    name="library scores by rank",
                ),
                rrb.TextDocumentView(origin=f"{P}/library/table", name="library ranking"),
            )
        )
        shares.append(3)
    if (has or {}).get("fusion"):
        f = f"{P}/plots/fusion"
        side.append(
            rrb.Horizontal(
                rrb.TimeSeriesView(origin=f, contents=[f"+ {f}/disagreement", f"+ {f}/std"], name="fusion (m)"),
                rrb.TimeSeriesView(origin=f, contents=[f"+ {f}/policy_label_std"], name="fusion label std (m/s)"),
                rrb.TimeSeriesView(
                    origin=f, contents=[f"+ {f}/weight/**", f"+ {f}/policy_uncertainty"], name="fusion weights (0-1)"
                ),
            )
        )
        shares.append(2)
    side.append(rrb.TextDocumentView(origin=f"{P}/metrics", name="metrics"))
    shares.append(5)
    eye = None
    box = (has or {}).get("transport_box")
    look = (has or {}).get("look")
    if box:
        eye = framing_eye(box[:3], box[3:], margin=1.05)
    elif look:
        c, r = np.asarray(look[:3], float), max(float(look[3]), 0.1)
        eye = rrb.EyeControls3D(position=c + r * np.array([1.1, -1.6, 1.1]), look_target=c, eye_up=[0.0, 0.0, 1.0])
    view3d = rrb.Spatial3DView(
        origin=f"{P}/world", contents=[f"+ {P}/world/**", f"- {P}/world/sim/**"], name="transport", eye_controls=eye
    )
    return rrb.Horizontal(view3d, rrb.Vertical(*side, row_shares=shares), column_shares=[3, 2], name=name)


def run_blueprint(pairs: list[tuple[str, dict]], summary: bool = True, collapse_panels: bool = False):
    """Tabs: the run summary, then per pair (``pairs``: (name, has) from the loggers) its transport
    and replay tabs. The selection panel starts collapsed (the views get the width); the left panel
    (the recordings, i.e. a batch's pairs, and the entities) stays, the time panel is its one-line bar."""
    import rerun.blueprint as rrb

    from ptcore.viz.mujoco_scene import replay_blueprint

    tabs = []
    for n, h in pairs:
        tabs.append(pair_blueprint(n, h))
        if h is None or h.get("replay"):  # the robot doing the task, beside its force and uncertainty
            tabs.append(replay_blueprint(n, has=h))
    if summary:
        tabs.insert(0, rrb.TextDocumentView(origin="run/summary", name="summary"))
    root = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs, active_tab=1 if summary and len(tabs) > 1 else 0)
    if collapse_panels:
        return rrb.Blueprint(root, collapse_panels=True)
    # the time panel as its one-line bar: the views get the height (the metrics table most)
    # and on the skill's timeline (the viewer may otherwise pick log_time, where the plots are empty)
    return rrb.Blueprint(
        root,
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="expanded"),
        rrb.TimePanel(state="collapsed", timeline="time"),
    )


def index_blueprint():
    """The batch's index recording: the summary table of every pair (each pair is its own recording)."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.TextDocumentView(origin="run/summary", name="summary"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="expanded"),
        rrb.TimePanel(state="collapsed"),
    )


def group_has(rows: list[dict]) -> dict[str, dict]:
    """{group: what its ok pairs recorded, merged}: any pair's view is laid out, the eyes frame every pair."""
    out: dict[str, dict] = {}
    for r in rows:
        if r.get("status") != "ok" or not r.get("rerun_has"):
            continue
        h, g = r["rerun_has"], out.setdefault(pair_group(r["pair"]), {})
        for k, v in h.items():
            if k.endswith("_box") and v and g.get(k):
                g[k] = [*np.minimum(g[k][:3], v[:3]).tolist(), *np.maximum(g[k][3:], v[3:]).tolist()]
            elif k.endswith("_box") or k == "look":
                g.setdefault(k, v)
            else:
                g[k] = bool(g.get(k)) or bool(v)
    return out


def finish_batch(sink: dict, rows: list[dict], columns: list[str], parts_dir=None, run_rec=None) -> Path | None:
    """End a batch's recording: the index recording (the summary table), one blueprint per group of
    pairs (:func:`pair_application_id`; each pair is its own recording, listed in the viewer's
    sources panel) and, for a file sink, every part merged into ``sink["path"]`` (returned): the
    index, the blueprints, then the pairs from the last to the first."""
    import rerun as rr

    groups = group_has(rows)
    if sink.get("mode", "save") != "save":
        log_summary(run_rec, rows, columns)
        run_rec.send_blueprint(index_blueprint())
        for g, has in groups.items():
            rec = rr.RecordingStream(pair_application_id(g), recording_id=sink.get("recording_id"))
            rec.connect_grpc(sink.get("url") or None)
            rec.send_blueprint(run_blueprint([(g, has)], summary=False))
            rec.flush()
            rec.disconnect()
        return None
    from ptcore.io import OutputGuard

    parts_dir = Path(parts_dir)
    head = parts_dir / "index.rrd"
    with recording(sink, path=head, blueprint=index_blueprint(), name="pt batch: summary") as rec:
        log_summary(rec, rows, columns)
    layouts = []
    for k, (g, has) in enumerate(groups.items()):
        part = parts_dir / f"layout_{k:04d}.rbl"
        with OutputGuard(overwrite=True).file(part, suffix=".rbl") as tmp:
            run_blueprint([(g, has)], summary=False).save(pair_application_id(g), str(tmp))
        layouts.append(part)
    # the viewer shows each recording as it arrives: the batch's first pair comes last, so that it is
    # the one on screen once everything is in
    pairs = sorted((p for p in parts_dir.glob("*.rrd") if p != head), reverse=True)
    return merge_recordings([head, *layouts, *pairs], sink["path"])


def log_summary(rec, rows: list[dict], columns: list[str], title: str = "policy transport run") -> None:
    import rerun as rr

    head = "| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n"
    body = "".join("| " + " | ".join(_cell(r.get(c, "")) for c in columns) + " |\n" for r in rows)
    errors = "".join(f"- **{r['pair']}**: {r.get('error', '')}\n" for r in rows if r.get("status") != "ok")
    text = f"# {title}\n\n{head}{body}" + (f"\n## failed\n\n{errors}" if errors else "")
    rec.log("run/summary", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)


def rerun_executable() -> list[str]:
    """The ``rerun`` CLI shipped with rerun-sdk (the venv's, else PATH's)."""
    exe = Path(sys.executable).with_name("rerun")
    if exe.is_file():
        return [str(exe)]
    found = shutil.which("rerun")
    if found:
        return [found]
    return [sys.executable, "-m", "rerun"]


def merge_recordings(parts: list[str | os.PathLike], output: str | os.PathLike) -> Path:
    """Merge ``.rrd`` / ``.rbl`` parts into ``output`` (atomically) with ``rerun rrd merge``."""
    from ptcore.io import atomic_output

    parts = [str(p) for p in parts if Path(p).is_file() and Path(p).stat().st_size > 0]
    if not parts:
        raise ValueError(f"{output}: no recording parts to merge")
    with atomic_output(output, suffix=".rrd") as tmp:
        proc = subprocess.run(
            [*rerun_executable(), "rrd", "merge", *parts, "-o", str(tmp)], capture_output=True, text=True
        )
        if proc.returncode != 0:
            from ptcore.io import OutputSpaceError, disk_full

            if disk_full(Path(output).parent):
                raise OutputSpaceError(f"{output}: no space left on device")
            raise ValueError(f"{output}: rerun rrd merge failed: {' '.join(proc.stderr.split())[-300:]}")
    return Path(output)


def screenshot(rrd, png, wait: float = 8.0, port: int = 9877, timeout: float = 60.0, at: float | None = None) -> Path:
    """Render a recording headless (Rerun's offscreen viewer, 1920x1080) to ``png``; returns the path.

    Needs a Vulkan driver (Mesa's lavapipe on machines without a GPU); waits until the viewer has
    loaded everything, puts the time cursor at ``at`` seconds (paused) when given, then waits
    ``wait`` more seconds for the views to draw.
    """
    import time

    from rerun.experimental import ViewerClient

    from ptcore.io import atomic_output

    exe = rerun_executable()
    client = ViewerClient.spawn(
        headless=True, port=port, hide_welcome_screen=True, executable_path=exe[0] if len(exe) == 1 else None
    )
    try:
        deadline = time.monotonic() + timeout
        while True:
            try:
                client.open(str(Path(rrd).resolve()))
                break
            except Exception:  # the viewer is still starting
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        while client.get_state().loading and time.monotonic() < deadline:
            time.sleep(0.5)
        if at is not None:
            client.set_time("time", duration=float(at), play_state="paused")
        time.sleep(wait)
        with atomic_output(png, suffix=".png") as tmp:
            client.save_screenshot(str(tmp))
            for _ in range(100):  # the viewer writes the file asynchronously
                if tmp.stat().st_size > 0:
                    break
                time.sleep(0.1)
            if tmp.stat().st_size == 0:
                raise ValueError(f"{png}: the headless viewer wrote no screenshot")
    finally:
        client.quit()
    return Path(png)
