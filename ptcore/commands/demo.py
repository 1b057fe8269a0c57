"""``pt demo``: the main job on bundled data."""

from __future__ import annotations

from pathlib import Path

NAME = "demo"


def add_parser(subparsers):
    p = subparsers.add_parser(NAME, help="transport the bundled example and write a picture of it")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo)")
    p.add_argument("--method", default="gp", help="transport method (default gp)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    import numpy as np

    from ptcore import PolicyTransport
    from ptcore.examples import surface_cleaning_2d
    from ptcore.plotting import plot_transport_2d

    ex = surface_cleaning_2d()
    tp = PolicyTransport(method=args.method).fit(ex["source"], ex["target"])
    out = tp.transport(ex["demo"], velocities=np.gradient(ex["demo"], axis=0))
    png = plot_transport_2d(tp, ex["demo"], args.out / "transport_2d.png", title=f"pt demo: 2-D surface cleaning, method={args.method}")
    print(f"2-D surface cleaning: {len(ex['source'])} keypoints, {len(ex['demo'])} labels")
    print(f"  keypoint RMSE {tp.keypoint_rmse:.3g}, det J > 0 on {out.det_positive_fraction:.1%} of labels, "
          f"mean position std {out.position_std.mean():.3g}")
    print(f"  picture: {png}")
    return 0
