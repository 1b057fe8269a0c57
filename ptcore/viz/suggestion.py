"""Rerun view of a keypoint suggestion (``pt keypoints suggest --rerun``): where to look next.

Entities under ``suggest/``:

- ``world/candidates``: every candidate source keypoint, coloured (viridis) by how much it alone would
  lower the expected std (``KeypointSuggestion.gain``), its value in mm as the label;
- ``world/observed``: the keypoints the map is fitted on (grey);
- ``world/chosen``: the chosen ones, numbered in the order chosen;
- ``world/demo/before`` and ``world/demo/after``: the demonstration's positions, each point's radius
  twice the expected position std before and after the chosen keypoints (the std band, as a tube);
- ``plots/std/before``, ``plots/std/after``: the std per label (timeline ``label``), and
  ``plots/expected_std`` (timeline ``keypoints_added``): the criterion after each addition.
"""

from __future__ import annotations

import numpy as np

from ptcore.viz.rerun_log import _colormap, _marker_radius

PREFIX = "suggest"


def log_suggestion(rec, suggestion, candidates, observed, along, unit: str = "mm", prefix: str = PREFIX) -> None:
    """Log a :class:`ptcore.maps.selection.KeypointSuggestion` of ``candidates`` (C, 3) for a map fitted on
    ``observed`` (N, 3), along the points ``along`` (M, 3) (the source scene's frame), to ``rec``."""
    import rerun as rr

    candidates = np.asarray(candidates, float)
    observed = np.asarray(observed, float)
    along = np.asarray(along, float)
    scale = 1e3 if unit == "mm" else 1.0
    radius = _marker_radius(np.vstack([candidates, observed]))
    gain = np.asarray(suggestion.gain, float)
    rec.log(
        f"{prefix}/world/candidates",
        rr.Points3D(
            candidates,
            colors=_colormap(gain, max(float(gain.max(initial=0.0)), 1e-12)),
            radii=radius,
            labels=[f"{scale * g:.2g}" for g in gain],
            show_labels=False,
        ),
        static=True,
    )
    rec.log(f"{prefix}/world/observed", rr.Points3D(observed, colors=(150, 150, 150), radii=radius), static=True)
    rec.log(
        f"{prefix}/world/chosen",
        rr.Points3D(
            suggestion.points,
            colors=(229, 57, 53),
            radii=1.6 * radius,
            labels=[str(i + 1) for i in range(len(suggestion.order))],
            show_labels=True,
        ),
        static=True,
    )
    if suggestion.criterion == "position":  # the std band: the labels' expected std as a tube around the path
        for name, row, colour in (("before", 0, (244, 160, 0, 90)), ("after", -1, (30, 136, 229, 140))):
            std = suggestion.query_std[row]
            rec.log(
                f"{prefix}/world/demo/{name}",
                rr.Points3D(along, colors=colour, radii=np.maximum(2.0 * std, 1e-4)),
                static=True,
            )
    rec.log(f"{prefix}/world/demo/path", rr.LineStrips3D([along], colors=(90, 90, 90), radii=0.001), static=True)
    label = rr.TimeColumn("label", sequence=np.arange(len(along)))
    for name, row in (("before", 0), ("after", -1)):
        rec.send_columns(
            f"{prefix}/plots/std/{name}",
            indexes=[label],
            columns=rr.Scalars.columns(scalars=scale * suggestion.query_std[row]),
        )
    steps = rr.TimeColumn("keypoints_added", sequence=np.arange(len(suggestion.std)))
    rec.send_columns(
        f"{prefix}/plots/expected_std", indexes=[steps], columns=rr.Scalars.columns(scalars=scale * suggestion.std)
    )
