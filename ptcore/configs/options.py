"""The declared options of everything a config section configures, as dataclasses.

A section's ``options`` table is checked against these fields (name, and type by annotation and
default) before any work: :class:`MAP_OPTIONS` per residual map method, :class:`PolicyOptions`
for :class:`ptcore.policy.GPPolicy`, :class:`ReplayOptions` for :func:`ptcore.sim.replay.replay`;
the keypoint section's are the extractors' own config dataclasses (``ptcore.keypoints.METHODS``).
A new option of any of those is declared here too: ``tests/test_config_sections.py`` fails until
the fields below match the signature they describe (names and defaults).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "GPMapOptions",
    "SVGPMapOptions",
    "AutoMapOptions",
    "LWTMapOptions",
    "EnsembleMapOptions",
    "MAP_OPTIONS",
    "PolicyOptions",
    "ReplayOptions",
    "REPLAY_RESERVED",
]


@dataclass(frozen=True)
class _InvertibleOptions:
    invertible: bool = True
    min_det: float = 0.1


@dataclass(frozen=True)
class GPMapOptions(_InvertibleOptions):
    """:class:`ptcore.maps.gp.ExactGPResidual` (``--method gp``)."""

    lengthscale: float | list[float] | None = None
    signal_std: float | None = None
    noise_std: float | None = None
    noise_min: float = 1e-4
    min_noise_std: float | None = None
    optimize: bool = True
    max_iter: int = 100
    backend: str = "numpy"
    min_lengthscale: float | None = None
    flat_tol: float = 0.25
    principal_axes: bool = True
    lengthscale_bounds: list[float] | None = None
    signal_var_bounds: list[float] | None = None
    isotropic: bool = False
    optimize_noise: bool = True
    normalize: bool = True
    max_memory_gb: float | None = 4.0
    hyper_subsample: int | None = 2000
    warm_start: bool = False
    gamma_fit: str = "kabsch"  # or "gls": gamma as the GLS estimate given the GP (ptcore.maps.gamma_gls)


@dataclass(frozen=True)
class SVGPMapOptions(_InvertibleOptions):
    """:class:`ptcore.maps.svgp.SVGPResidual` (``--method svgp``)."""

    n_inducing: int = 100
    n_iter: int = 150
    batch_size: int = 512
    lr: float = 0.02
    ngd_lr: float | None = None
    optimizer: str = "ngd"
    init: str = "kmeans"
    learn_inducing: bool = False
    jitter: float = 1e-6
    noise_floor: float = 1e-7


@dataclass(frozen=True)
class AutoMapOptions(SVGPMapOptions, GPMapOptions):
    """:class:`ptcore.maps.auto.AutoResidual` (``--method auto``): the exact GP below ``crossover``
    keypoints, else the SVGP; takes either's options."""

    max_memory_gb: float = 4.0
    crossover: int = 800


@dataclass(frozen=True)
class LWTMapOptions:
    """:class:`ptcore.maps.lwt.LWTResidual` (``--method lwt``)."""

    n_steps: int = 300
    beta: float = 0.5
    safety: float = 0.9
    tol: float = 1e-5


@dataclass(frozen=True)
class EnsembleMapOptions:
    """:class:`ptcore.maps.enn.EnsembleResidual` (``--method enn``)."""

    n_models: int = 5
    hidden: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    n_epochs: int = 1500
    lr: float = 0.005
    weight_decay: float = 0.0


class _NoOptions:
    """The affine map alone takes no residual options."""


#: map method -> its declared options (a method registered in ptcore.maps.METHODS but not here takes none)
MAP_OPTIONS: dict[str, type] = {
    "affine": _NoOptions,
    "gp": GPMapOptions,
    "svgp": SVGPMapOptions,
    "auto": AutoMapOptions,
    "lwt": LWTMapOptions,
    "enn": EnsembleMapOptions,
}


@dataclass(frozen=True)
class PolicyOptions:
    """:class:`ptcore.policy.GPPolicy` arguments (the refit on the transported labels)."""

    length_scale: float = 0.1
    phase_length_scale: float = 0.03
    noise: float = 1e-3
    max_labels: int = 300
    stabilization: float = 0.1
    phase_stabilization: float = 1.0
    attractor_limit: float = 0.05
    lower_stiffness: bool = True
    uncertainty_threshold: float = 0.5
    min_stiffness_fraction: float = 0.2
    default_stiffness: float | list = 600.0  # a number or a 3x3 matrix
    default_damping: float | list = 69.2820323027551  # 2 sqrt(1200): damping of the default stiffness


#: replay() arguments the pipeline sets itself (not options)
REPLAY_RESERVED = frozenset({"policy", "task", "scene_params", "spec", "model_data", "video", "seed", "observer"})


@dataclass(frozen=True)
class ReplayOptions:
    """:func:`ptcore.sim.replay.replay` arguments a user may set (``--replay.KEY``)."""

    duration: float | None = None
    policy_rate: float = 100.0
    start_noise: float = 0.0
    start_position: list[float] | None = None
    start_orientation: list[float] | None = None
    settle: float = 0.3
    video_fps: int = 25
    video_size: tuple[int, int] = (480, 640)
    metrics_options: dict | None = None
    reference_limit: float | None = 0.02
    controller: str = "native"
    record_rate: float | None = 100.0
    scene_motion: dict | None = None
    camera_rate: float | None = None
    keypoint_noise: float = 0.0
    keypoint_options: dict | None = None
