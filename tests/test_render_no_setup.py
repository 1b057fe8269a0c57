"""Rendering in a plain shell: MUJOCO_GL removed from the environment, ptcore chooses EGL (else OSMesa)
before mujoco is imported (ptcore/sim/gl.py); with neither library, one line naming both."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from ptcore.sim import gl

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "reshelving"


def _plain_env() -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    return env


# a process in which the named shared libraries do not load (as on a machine without them)
_HIDE = """
import ctypes, sys
_real = ctypes.CDLL.__init__
def _init(self, name, *a, **k):
    if name and any(str(name).startswith(h) for h in {hidden!r}):
        raise OSError(f"{{name}}: cannot open shared object file")
    _real(self, name, *a, **k)
ctypes.CDLL.__init__ = _init
"""


def _run(code: str, hidden=(), timeout: float = 240) -> subprocess.CompletedProcess:
    script = (_HIDE.format(hidden=tuple(hidden)) if hidden else "") + code
    return subprocess.run(
        [sys.executable, "-c", script], env=_plain_env(), cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


def test_choose_platform_order():
    env: dict = {}
    assert gl.choose_platform(env, loadable=lambda n: True, modules={}) == "egl" and env["MUJOCO_GL"] == "egl"
    env = {}
    assert gl.choose_platform(env, loadable=lambda n: "OSMesa" in n, modules={}) == "osmesa"
    assert env["MUJOCO_GL"] == "osmesa"
    env = {}
    assert gl.choose_platform(env, loadable=lambda n: False, modules={}) is None and "MUJOCO_GL" not in env
    env = {"PYOPENGL_PLATFORM": "osmesa"}  # mujoco's EGL back-end would refuse it: OSMesa or nothing
    assert gl.choose_platform(env, loadable=lambda n: True, modules={}) == "osmesa"
    env = {"PYOPENGL_PLATFORM": "osmesa"}
    assert gl.choose_platform(env, loadable=lambda n: "EGL" in n, modules={}) is None
    env = {"MUJOCO_GL": "glfw"}
    assert gl.choose_platform(env, loadable=lambda n: True, modules={}) == "glfw" and env["MUJOCO_GL"] == "glfw"
    env = {}
    assert gl.choose_platform(env, loadable=lambda n: True, modules={"mujoco": object()}) is None  # too late
    assert "MUJOCO_GL" not in env


def test_render_observation_without_mujoco_gl():
    """A camera frame of a sample scene renders in a subprocess without MUJOCO_GL (as the sample-data
    script and the dataset generator render), through EGL here; the image is not blank."""
    code = (
        "import os, numpy as np, ptcore\n"
        "from ptcore.sim import scenes\n"
        "f = scenes.render_observation('reshelving')\n"
        "print(os.environ.get('MUJOCO_GL'), f.color.shape, float(f.color.std()), float((f.depth > 0).mean()))\n"
    )
    res = _run(code)
    assert res.returncode == 0, res.stderr[-2000:]
    platform, *rest = res.stdout.split()
    assert platform in ("egl", "osmesa")
    std, depth_hit = float(rest[-2]), float(rest[-1])
    assert std > 5.0  # a lit scene, not a blank frame
    assert depth_hit > 0.5  # the table fills most of the view


def test_replay_video_without_mujoco_gl(tmp_path):
    """`pt replay --video out.mp4` in a plain shell writes a video that OpenCV reads back, and nothing else."""
    import cv2

    out = tmp_path / "out" / "r.mp4"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "ptcore.cli",
            "replay",
            str(DATA / "demonstration.mcap"),
            str(DATA / "scene_0.mcap"),
            "--video",
            str(out),
        ],
        env=_plain_env(),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert sorted(p.name for p in out.parent.iterdir()) == ["r.mp4"]  # no temporary file left
    cap = cv2.VideoCapture(str(out))
    ok, frame = cap.read()
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    assert ok and frame.shape == (480, 640, 3) and n >= 25
    assert float(np.std(frame)) > 5.0


def test_osmesa_fallback_is_chosen_without_egl():
    """No libEGL but an OSMesa: ptcore sets MUJOCO_GL=osmesa before mujoco is imported. Where OSMesa is
    really installed the frame renders; else (here OSMesa only appears to load while ptcore chooses)
    the render fails in one line naming the platform and the libraries."""
    really = any(gl._loadable(lib) for lib in gl.PLATFORMS[1][1])
    code = (
        "import ctypes, os\n"
        "_real = ctypes.CDLL.__init__\n"
        "def _init(self, name, *a, **k):\n"
        "    if name and str(name).startswith('libEGL'):\n"
        "        raise OSError(f'{name}: cannot open shared object file')\n"
        f"    if name and str(name).startswith('libOSMesa') and not {really}:\n"
        "        return\n"
        "    _real(self, name, *a, **k)\n"
        "ctypes.CDLL.__init__ = _init\n"
        "import ptcore\n"
        "ctypes.CDLL.__init__ = _real\n"
        "from ptcore.sim import scenes\n"
        "print('GL', os.environ.get('MUJOCO_GL'))\n"
        "try:\n"
        "    f = scenes.render_observation('reshelving')\n"
        "    print('RENDERED', float(f.color.std()))\n"
        "except OSError as exc:\n"
        "    print('ERROR', type(exc).__name__, exc)\n"
    )
    res = _run(code)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "GL osmesa" in res.stdout
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith(("RENDERED", "ERROR"))]
    assert len(lines) == 1, res.stdout
    if really:
        assert lines[0].startswith("RENDERED") and float(lines[0].split()[1]) > 5.0
    else:
        assert lines[0].startswith("ERROR RenderUnavailable") and "MUJOCO_GL=osmesa" in lines[0]
        assert "libOSMesa" in lines[0]


def test_no_gl_library_is_one_line(tmp_path):
    """Neither EGL nor OSMesa: `pt replay --video` ends with one line naming both libraries, no video file."""
    out = tmp_path / "v.mp4"
    code = (
        "import sys\nfrom ptcore.cli import main\n"
        f"sys.exit(main(['replay', {str(DATA / 'demonstration.mcap')!r}, {str(DATA / 'scene_0.mcap')!r}, "
        f"'--video', {str(out)!r}]))\n"
    )
    res = _run(code, hidden=("libEGL", "libOSMesa"), timeout=400)
    assert res.returncode == 1, res.stderr[-2000:]
    err = res.stderr.strip().splitlines()
    assert err and err[-1].startswith("pt replay: error: MuJoCo cannot render offscreen")
    assert "libEGL.so.1" in err[-1] and "libOSMesa" in err[-1] and "Traceback" not in res.stderr
    assert list(tmp_path.iterdir()) == []
