"""Policy transportation: transport a demonstrated robot policy to a new scene through a map
phi = gamma + psi(gamma) fitted on paired source and target keypoints (Franzese et al.)."""

from __future__ import annotations

__version__ = "0.3.0"

# MuJoCo reads MUJOCO_GL once, when it is first imported: choose the offscreen platform (EGL, else
# OSMesa) before any ptcore module imports mujoco (ptcore/sim/gl.py says how and why).
from ptcore.sim.gl import choose_platform as _choose_gl_platform  # noqa: E402

_choose_gl_platform()

__all__ = ["PolicyTransport", "TransportResult", "Keypoints", "OnlinePolicy", "__version__"]


def __getattr__(name: str):
    # Lazy exports: `import ptcore` (and `pt --help`) must not pay for torch/gpytorch.
    if name in ("PolicyTransport", "TransportResult"):
        from ptcore import transport

        return getattr(transport, name)
    if name == "OnlinePolicy":
        from ptcore.online import OnlinePolicy

        return OnlinePolicy
    if name == "Keypoints":
        from ptcore.types import Keypoints

        return Keypoints
    raise AttributeError(f"module 'ptcore' has no attribute {name!r}")
