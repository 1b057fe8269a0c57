"""Rerun blueprints: the views of a pair (transport, cameras, plots, metrics), its replay tab, a
run of pairs and a batch's index; the eyes frame what was logged."""

from __future__ import annotations

import numpy as np

from ptcore.viz.sinks import pair_group, pair_prefix

VIEW_3D_BACKGROUND = (238, 238, 238)  # the 3-D views' solid background (light grey, near the default gradient's)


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
    # no infinite line grid and a solid background: two full-view shader passes fewer each frame, which a
    # software rasteriser redraws after every 10 ms of loading (the lattice and keypoints give the scale)
    view3d = rrb.Spatial3DView(
        origin=f"{P}/world",
        contents=[f"+ {P}/world/**", f"- {P}/world/sim/**"],
        name="transport",
        eye_controls=eye,
        line_grid=False,
        background=VIEW_3D_BACKGROUND,
    )
    return rrb.Horizontal(view3d, rrb.Vertical(*side, row_shares=shares), column_shares=[3, 2], name=name)


def run_blueprint(pairs: list[tuple[str, dict]], summary: bool = True, collapse_panels: bool = False):
    """Tabs: the run summary, then per pair (``pairs``: (name, has) from the loggers) its transport
    and replay tabs. The selection panel starts collapsed (the views get the width); the left panel
    (the recordings, i.e. a batch's pairs, and the entities) stays, the time panel is its one-line bar."""
    import rerun.blueprint as rrb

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


def framing_eye(lo, hi, direction=(1.0, -1.25, 0.75), margin: float = 1.15):
    """An orbital eye that shows the whole box ``lo``..``hi``: it looks at the box's centre from
    ``direction``, far enough that the box's bounding sphere fits the 3-D view's vertical field of
    view (the viewer's default, about 55 degrees) with ``margin``. Returns ``rrb.EyeControls3D``."""
    import rerun.blueprint as rrb

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.05)
    d = np.asarray(direction, float)
    distance = margin * radius / np.sin(np.deg2rad(55.0) / 2)
    return rrb.EyeControls3D(position=c + distance * d / np.linalg.norm(d), look_target=c, eye_up=[0.0, 0.0, 1.0])


def replay_blueprint(name: str, root: str | None = None, has: dict | None = None):
    """The replay tab of pair ``name``: the 3-D scene (robot, objects, contacts, attractor and
    stiffness, the transported path and its 2-sigma ellipsoids, the executed path) beside the
    contact force and policy uncertainty plots (and the simulated camera when
    ``has["sim_camera"]``). The eye frames ``has["scene_box"]`` (lo + hi, the robot and the scene
    over the replay, :func:`scene_bounds`), else ``has["look"]`` (as PairLogger's). Rerun's time
    cursor is one per recording, so scrubbing any plot moves the robot. ``root`` defaults to
    ``<pair>/world/sim``. Returns an ``rrb.Horizontal`` to use as a tab."""
    import rerun.blueprint as rrb

    P = pair_prefix(name)
    root = root or f"{P}/world/sim"
    contents = [
        f"+ {root}/**",
        f"+ {P}/world/transported/path",
        f"+ {P}/world/transported/uncertainty",
        f"+ {P}/world/replay/**",
    ]
    box = (has or {}).get("scene_box")
    look = (has or {}).get("look")
    if box:
        eye = framing_eye(box[:3], box[3:])
    else:
        c = np.asarray(look[:3], float) if look else np.array([0.45, 0.0, 0.25])
        r = max(float(look[3]), 0.35) if look else 0.6
        eye = rrb.EyeControls3D(position=c + r * np.array([0.9, -1.2, 0.8]), look_target=c, eye_up=[0.0, 0.0, 1.0])
    # no line grid (the floor is drawn) and a solid background: cheaper frames (as the transport view)
    view3d = rrb.Spatial3DView(
        origin=f"{P}/world",
        contents=contents,
        name="replay",
        eye_controls=eye,
        line_grid=False,
        background=VIEW_3D_BACKGROUND,
    )
    side = [
        rrb.TimeSeriesView(origin=f"{P}/replay/force", name="contact force (N)"),
        rrb.TimeSeriesView(
            origin=f"{P}/replay/uncertainty", name="policy uncertainty", axis_y=rrb.ScalarAxis(range=(0.0, 1.0))
        ),
    ]
    if (has or {}).get("sim_camera"):
        side.insert(0, rrb.Spatial2DView(origin=f"{root}/camera", name="simulated camera"))
    return rrb.Horizontal(view3d, rrb.Vertical(*side), column_shares=[3, 1], name=f"{name}: replay")
