"""A replay's ``--video``: an .mp4 or a folder of PNG frames rendered offscreen, written under a
temporary name through the output guard and renamed only when the replay ends well."""

from __future__ import annotations

import errno
from pathlib import Path

from ptcore.io import Discard, OutputGuard, OutputSpaceError, disk_full
from ptcore.sim.gl import renderer as make_renderer


def video_setup(model, video, fps, size, dt):
    """(renderer, frames folder, mp4 writer, render every n steps, the guarded output) of ``--video``.

    The .mp4 (or the PNG folder) is written under a temporary name beside its target through the
    output guard and renamed by :func:`video_close` when the replay ends: a failed or interrupted
    replay leaves no partial video.
    """
    if video is None:
        return None, None, None, 1, None
    h, w = size
    renderer = make_renderer(model, h, w)
    every = max(1, int(round(1.0 / (fps * dt))))
    path = Path(video)
    guard = OutputGuard(overwrite=True)
    if path.suffix.lower() == ".mp4":
        import cv2  # OpenCV: heavy, only for a video

        out = guard.file(path, suffix=".mp4")
        tmp = out.__enter__()
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            out.__exit__(Discard, Discard("no mp4 encoder"), None)
            renderer.close()
            raise ValueError(f"--video: cannot write {path} (no mp4 encoder); give a directory for PNG frames")
        return renderer, path, writer, every, out
    out = guard.folder(path) if not path.is_dir() or not any(path.iterdir()) else None
    frames = out.__enter__() if out is not None else path  # an existing folder with files: frames added in place
    _FRAME_TARGETS[Path(frames)] = path
    return renderer, frames, None, every, out


_FRAME_TARGETS: dict[Path, Path] = {}  # the temporary PNG folder of a --video folder -> the folder named


def video_frame(renderer, data, frames_dir, writer, k):
    """Render frame ``k`` into the mp4 ``writer`` (``frames_dir``: then the .mp4's path) or as a PNG
    into ``frames_dir``."""
    cam = "camera" if _has_camera(renderer.model if hasattr(renderer, "model") else None) else -1
    renderer.update_scene(data, camera=cam)
    img = renderer.render()
    if writer is not None:
        writer.write(img[:, :, ::-1])
        if disk_full(frames_dir):  # OpenCV drops frames it cannot write with a warning each: stop at once
            raise OutputSpaceError(f"{frames_dir}: no space left on device")
    else:
        import cv2  # OpenCV: heavy, only for a video

        frame = frames_dir / f"frame_{k:05d}.png"
        if not cv2.imwrite(str(frame), img[:, :, ::-1]):  # OpenCV reports a failed write only so
            target = _FRAME_TARGETS.get(Path(frames_dir), frames_dir)
            if disk_full(frames_dir):
                raise OutputSpaceError(f"{target}: no space left on device")
            raise OSError(errno.EIO, f"cannot write frame {frame.name}", str(target))


def _has_camera(model) -> bool:
    if model is None:
        return False
    try:
        model.camera("camera")
        return True
    except KeyError:
        return False


def video_close(renderer, writer, out=None, ok: bool = True, path=None):
    if writer is not None:
        writer.release()
    if renderer is not None:
        renderer.close()
    if out is not None:
        if ok and writer is not None and path is not None and disk_full(Path(path).parent):
            # OpenCV's VideoWriter drops frames it cannot write without a word: a full disk fails here
            full = OSError(errno.ENOSPC, "no space left on device")
            out.__exit__(OSError, full, None)  # raises the guard's one-line error, removes the temporary file
            raise full
        if ok:
            out.__exit__(None, None, None)
        else:
            out.__exit__(Discard, Discard("replay failed"), None)
