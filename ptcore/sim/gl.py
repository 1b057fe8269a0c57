"""The OpenGL platform MuJoCo renders with, chosen before ``mujoco`` is first imported.

MuJoCo's Python package reads ``MUJOCO_GL`` once, while ``import mujoco`` runs
(``mujoco.rendering.classic.gl_context``); unset, it takes GLFW, which needs a display, and every
offscreen render of a plain shell ends in ``mujoco.FatalError: an OpenGL platform library has not
been loaded``. Setting the variable later changes nothing. So ``ptcore/__init__.py`` calls
:func:`choose_platform` before any ptcore module can import mujoco (every ``import ptcore.x`` runs
the package's init first; ``ptcore.sim.gl`` itself imports neither mujoco nor the rest of ptcore):

- ``MUJOCO_GL`` already set (by the user): kept as it is;
- ``PYOPENGL_PLATFORM`` set to ``egl`` or ``osmesa`` (by the user): that platform, where it loads;
- else EGL (headless, a GPU's driver or Mesa's software renderer) when ``libEGL`` loads,
- else OSMesa (software) when ``libOSMesa`` loads,
- else nothing is set, and :func:`renderer` raises :class:`RenderUnavailable`, one line naming the
  libraries it looked for and the Debian packages that hold them.

Every offscreen renderer in ptcore is made by :func:`renderer` (never ``mujoco.Renderer`` directly),
so that a render that cannot start fails with that one line, not a traceback.
"""

from __future__ import annotations

import ctypes
import os
import sys

__all__ = ["PLATFORMS", "RenderUnavailable", "choose_platform", "chosen_platform", "renderer", "check_can_render"]

#: (MUJOCO_GL value, the shared libraries that provide it, the Debian package), in order of preference
PLATFORMS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("egl", ("libEGL.so.1", "libEGL.so"), "libegl1"),
    ("osmesa", ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"), "libosmesa6"),
)

_CHOSEN: dict = {"platform": None, "how": "not chosen yet"}
_MARK = "PT_MUJOCO_GL_CHOSEN"  # set beside MUJOCO_GL when ptcore chose it, so that child processes know


class RenderUnavailable(OSError):
    """MuJoCo cannot render offscreen here (no EGL nor OSMesa, or mujoco chose GLFW without a display)."""


def _loadable(name: str) -> bool:
    try:
        ctypes.CDLL(name)
    except OSError:
        return False
    return True


def choose_platform(environ=None, loadable=_loadable, modules=None) -> str | None:
    """Set ``MUJOCO_GL`` in ``environ`` (default ``os.environ``) unless it is set; returns the platform.

    Child processes inherit the choice through the environment. ``loadable(name)`` says whether a
    shared library loads (``ctypes.CDLL``); ``modules`` (default ``sys.modules``) is where an earlier
    ``import mujoco`` is seen, after which the choice can no longer take effect.
    """
    environ = os.environ if environ is None else environ
    modules = sys.modules if modules is None else modules
    given = environ.get("MUJOCO_GL", "").strip()
    if given:  # the user's, or ptcore's own choice inherited by a child process (a worker)
        inherited = environ.get(_MARK) == given
        _CHOSEN.update(platform=given.lower(), how=f"{given}: chosen by ptcore" if inherited else "MUJOCO_GL as set")
        return given.lower()
    if "mujoco" in modules:
        _CHOSEN.update(platform=None, how="mujoco was imported before ptcore, with MUJOCO_GL unset (GLFW)")
        return None
    if not sys.platform.startswith("linux"):
        _CHOSEN.update(platform=None, how="MuJoCo's default for this system")
        return None
    # mujoco's EGL and OSMesa back-ends refuse a PyOpenGL platform other than their own
    pyopengl = environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    candidates = [p for p in PLATFORMS if p[0] == pyopengl] or PLATFORMS
    for name, libs, _ in candidates:
        if any(loadable(lib) for lib in libs):
            environ["MUJOCO_GL"] = name
            environ[_MARK] = name
            _CHOSEN.update(platform=name, how=f"{name}: the first of {', '.join(p[0] for p in PLATFORMS)} that loads")
            return name
    _CHOSEN.update(platform=None, how="no EGL or OSMesa library loads")
    return None


def chosen_platform() -> dict:
    """``{"platform": "egl" | "osmesa" | ... | None, "how": why}``: what :func:`choose_platform` decided."""
    return dict(_CHOSEN)


def _missing() -> str:
    return "; ".join(
        f"{name.upper() if name == 'egl' else 'OSMesa'}: {libs[0]} (Debian package {pkg})"
        for name, libs, pkg in PLATFORMS
    )


def renderer(model, height: int, width: int):
    """A ``mujoco.Renderer`` of ``height`` x ``width``, or :class:`RenderUnavailable` in one line."""
    # mujoco is heavy and must load after choose_platform has set MUJOCO_GL
    import mujoco

    try:
        return mujoco.Renderer(model, height=height, width=width)
    except ValueError:
        raise  # a size larger than the model's offscreen buffer: MuJoCo's own one-line message
    except Exception as exc:  # mujoco.FatalError, the ImportError of a backend that did not load, EGL errors
        raise RenderUnavailable(f"MuJoCo cannot render offscreen: {_why(exc)}") from None


def _why(exc: BaseException) -> str:
    detail = " ".join(str(exc).split())[:160]
    gl = os.environ.get("MUJOCO_GL", "").strip()
    if not gl:
        return f"{_CHOSEN['how']}; install {_missing()} (and import ptcore before mujoco)"
    if _CHOSEN["how"] == "MUJOCO_GL as set":
        return f"MUJOCO_GL={gl} ({detail}); unset MUJOCO_GL to let ptcore choose EGL or OSMesa ({_missing()})"
    other = "osmesa" if gl == "egl" else "egl"
    return f"MUJOCO_GL={gl}, chosen by ptcore ({detail}); try MUJOCO_GL={other} ({_missing()})"


def check_can_render() -> None:
    """Raise :class:`RenderUnavailable` now if no offscreen context can be made (an 8 x 8 render of an
    empty model, ~0.1 s): a command that will render checks this before any work."""
    # mujoco is heavy and must load after choose_platform has set MUJOCO_GL
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    r = renderer(model, 8, 8)
    r.close()
