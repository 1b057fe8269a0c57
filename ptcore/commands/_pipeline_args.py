"""Arguments shared by ``pt generalize``, ``pt batch``, ``pt serve`` and ``pt demo`` (not a command)."""

from __future__ import annotations

import json
from pathlib import Path

KEYPOINTS = ("auto", "apriltag", "grid", "dino", "points", "given")


def _kv(text: str) -> tuple[str, object]:
    if "=" not in text:
        raise ValueError(f"option {text!r}: expected KEY=VALUE")
    k, v = text.split("=", 1)
    try:
        return k.strip(), json.loads(v)
    except json.JSONDecodeError:
        return k.strip(), v


def add_config_arguments(p, replay_default: bool = False) -> None:
    g = p.add_argument_group("pipeline")
    g.add_argument("--keypoints", choices=KEYPOINTS, default="auto",
                   help="keypoint extractor (default auto: the episode's metadata, else per task: "
                        "reshelving/dressing apriltag, cleaning grid; else given/apriltag/points)")
    g.add_argument("--keypoint-option", "-K", action="append", default=[], metavar="KEY=VALUE",
                   help="extractor option, value as JSON (e.g. -K tag_size=0.04 -K center_only=true)")
    g.add_argument("--method", default="gp", help="transport map: affine, gp, svgp, lwt, enn (default gp)")
    g.add_argument("--map-option", "-M", action="append", default=[], metavar="KEY=VALUE",
                   help="map option, value as JSON (e.g. -M max_iter=100)")
    g.add_argument("--scale", action="store_true", help="fit an isotropic scale in the affine part")
    g.add_argument("--no-rotation", action="store_true", help="affine part without rotation")
    g.add_argument("--seed", type=int, default=0)
    if replay_default:
        g.add_argument("--no-replay", dest="replay", action="store_false", help="skip the policy refit + MuJoCo replay")
    else:
        g.add_argument("--replay", action="store_true", help="refit a policy and replay it in MuJoCo (metrics in the row)")
    g.add_argument("--cache", default=".pt-cache", metavar="DIR_OR_URL",
                   help="map cache folder or fsspec URL (default .pt-cache)")
    g.add_argument("--no-cache", action="store_true", help="refit every map (the cache is still written)")
    g.add_argument("--verbose", "-v", action="store_true", help="Prefect's INFO logs on the console")


def add_rerun_arguments(p, default_file: bool) -> None:
    g = p.add_argument_group("rerun")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--rerun", metavar="FILE.rrd", type=Path,
                   help="write the recording here" + (" (default OUT/run.rrd)" if default_file else ""))
    x.add_argument("--spawn", action="store_true", help="stream to a new local Rerun viewer")
    x.add_argument("--connect", metavar="URL", nargs="?", const="rerun+http://127.0.0.1:9876/proxy",
                   help="stream to a running viewer (default rerun+http://127.0.0.1:9876/proxy)")
    if default_file:
        x.add_argument("--no-rerun", action="store_true", help="no recording")


def add_runner_arguments(p) -> None:
    g = p.add_argument_group("scale-out")
    g.add_argument("--task-runner", choices=("default", "dask"), default="default",
                   help="default: a thread pool; dask: prefect-dask (LocalCluster or --dask-address)")
    g.add_argument("--dask-address", metavar="tcp://HOST:8786", help="an existing Dask scheduler (implies --task-runner dask)")
    g.add_argument("--workers", type=int, help="threads (default runner) or LocalCluster processes (default: cores, 2 for dask)")


def config_from_args(args) -> dict:
    from ptcore.pipeline import PipelineConfig

    cfg = PipelineConfig(
        keypoints=args.keypoints, keypoint_options=dict(_kv(t) for t in args.keypoint_option), method=args.method,
        scale=args.scale, rotation=not args.no_rotation, seed=args.seed,
        map_options=dict(_kv(t) for t in args.map_option), replay=bool(args.replay),
    )
    return cfg.to_json()


def sink_from_args(args, default_file: Path | None = None):
    from ptcore.viz.rerun_log import RerunSink

    if getattr(args, "no_rerun", False):
        return None
    return RerunSink.from_args(path=args.rerun or default_file, spawn=args.spawn, connect=args.connect)


HEADERS = {"n_keypoints": "keypoints", "keypoint_rmse": "kp RMSE m", "det_positive_fraction": "det J>0",
           "position_std_max": "std max m", "velocity_var_mean": "vel var", "cache_hit": "cached map",
           "replay_success": "replay ok", "seconds": "s"}


def print_table(rows: list[dict], columns: list[str], title: str = "") -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title or None, show_lines=False)
    for c in columns:
        table.add_column(HEADERS.get(c, c.replace("_", " ")), overflow="fold", no_wrap=c == "pair")
    for r in rows:
        cells = []
        for c in columns:
            v = r.get(c, "")
            if isinstance(v, float):
                v = f"{v:.3g}"
            elif isinstance(v, bool):
                v = "yes" if v else "no"
            cells.append(str(v) if v is not None else "")
        table.add_row(*cells, style=None if r.get("status", "ok") == "ok" else "red")
    Console(width=max(120, Console().width)).print(table)
