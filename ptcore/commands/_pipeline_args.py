"""Arguments shared by ``pt generalize``, ``pt batch``, ``pt serve`` and ``pt demo`` (not a command)."""

from __future__ import annotations

import json
from pathlib import Path

from ptcore import tasks
from ptcore.configs import KEYPOINT_METHODS as KEYPOINTS
from ptcore.configs import MAP_METHODS
from ptcore.episodes import OUTPUT_FORMATS

# --<section>.<key> VALUE: the typed config sections (ptcore.configs), keyed as in a task file;
# a key that is a field of the section (--map.method, --replay.enabled) sets it, any other key is one of
# its options (--map.lengthscale is [map.options] lengthscale); -K / -M are aliases of the options.
# --generate.KEY (pt generate only) has fields and no options: every key is one of the [generate] table's
SECTION_FLAGS = {
    "keypoint": "keypoints",
    "keypoints": "keypoints",
    "map": "map",
    "policy": "policy",
    "replay": "replay",
    "generate": "generate",
}
SECTION_HELP = {
    "keypoint": "the extractor's config",
    "map": "the residual map's arguments",
    "policy": "GPPolicy arguments",
    "replay": "replay() arguments",
}
_SECTION_FIELDS = {
    "keypoints": {"method"},
    "map": {"method", "scale", "rotation", "seed"},
    "policy": set(),
    "replay": {"enabled"},
}
_FIELDS_ONLY = {"generate"}  # sections whose every key is a field (checked by the section itself)


def _value(v: str):
    try:
        return json.loads(v)
    except json.JSONDecodeError:
        return v


def _kv(text: str) -> tuple[str, object]:
    if "=" not in text:
        raise ValueError(f"option {text!r}: expected KEY=VALUE")
    k, v = text.split("=", 1)
    return k.strip(), _value(v)


def parse_section_flags(extra: list[str]) -> dict[str, dict]:
    """``--map.lengthscale 0.1`` / ``--policy.noise=0.03`` / ``--map.method gp`` -> the sections' tables
    ({"map": {"method": "gp", "options": {"lengthscale": 0.1}}, ...}); anything else left over from
    argparse is a one-line error naming it."""
    out: dict[str, dict] = {s: {"options": {}} for s in _SECTION_FIELDS}
    out.update({s: {} for s in _FIELDS_ONLY})
    i = 0
    while i < len(extra):
        flag = extra[i]
        name, eq, value = flag.partition("=")
        section, dot, key = name.removeprefix("--").partition(".")
        if not (flag.startswith("--") and dot and section in SECTION_FLAGS and key):
            raise ValueError(
                f"{flag}: unknown option (sections: "
                + ", ".join(f"--{s}.KEY" for s in ("keypoints", "map", "policy", "replay", "generate"))
                + ")"
            )
        if not eq:
            if i + 1 >= len(extra):
                raise ValueError(f"{flag}: expected a value")
            value = extra[i + 1]
            i += 1
        table = out[SECTION_FLAGS[section]]
        if section in _FIELDS_ONLY or key in _SECTION_FIELDS[SECTION_FLAGS[section]]:
            table[key] = _value(value)
        else:
            table["options"][key] = _value(value)
        i += 1
    return out


def set_section_options(args, section: str, **options) -> None:
    """Set options of a section (``"replay"``: ``--replay.KEY``) as if given by their flags."""
    sections = getattr(args, "section_options", None) or {}
    sections.setdefault(section, {"options": {}}).setdefault("options", {}).update(options)
    args.section_options = sections


def add_task_arguments(g) -> None:
    g.add_argument(
        "--task",
        metavar="NAME_OR_FILE.toml",
        help=f"a built-in task ({', '.join(tasks.task_names())}) or a task file (docs/tasks.md); "
        "default: the episodes' own task",
    )
    g.add_argument(
        "--profile", metavar="FILE.toml", help="recording profile: which topics hold what (docs/episodes.md)"
    )


def add_config_arguments(
    p, replay_default: bool | None = False, keypoint_choices=KEYPOINTS, output_format: bool = False
) -> None:
    g = p.add_argument_group(
        "pipeline",
        description="section options (value as JSON; the keys of a task file's sections): "
        + ", ".join(f"--{s}.KEY VALUE ({h})" for s, h in SECTION_HELP.items())
        + "; a section's own fields too (--map.method, --map.rotation, --replay.enabled)",
    )
    add_task_arguments(g)
    g.add_argument(
        "--keypoints",
        choices=keypoint_choices,
        default="auto",
        help="keypoint extractor (default auto: the episode's metadata, else the task's recipe, "
        "else given/apriltag/points)",
    )
    g.add_argument(
        "--keypoint-option",
        "-K",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extractor option, value as JSON (e.g. -K tag_size=0.04 -K center_only=true)",
    )
    g.add_argument(
        "--method", default=None, help=f"transport map: {', '.join(MAP_METHODS)} (default: the task's, else gp)"
    )
    g.add_argument(
        "--map-option",
        "-M",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="map option, value as JSON (e.g. -M max_iter=100)",
    )
    g.add_argument("--scale", action="store_true", help="fit an isotropic scale in the affine part")
    g.add_argument("--no-rotation", action="store_true", help="affine part without rotation")
    g.add_argument(
        "--rotation",
        choices=("true", "false", "auto"),
        default=None,
        help="rotation of the affine part: true, false, or auto (off where the keypoints do not "
        "determine it: few tags, nearly collinear points; else by leave-one-out error); default: the task's",
    )
    g.add_argument("--seed", type=int, default=0)
    if replay_default is None:  # the command always replays
        p.set_defaults(replay=True)
    elif replay_default:
        g.add_argument("--no-replay", dest="replay", action="store_false", help="skip the policy refit + MuJoCo replay")
    else:
        g.add_argument(
            "--replay", action="store_true", help="refit a policy and replay it in MuJoCo (metrics in the row)"
        )
    g.add_argument(
        "--cache", default=".pt-cache", metavar="DIR_OR_URL", help="map cache folder or fsspec URL (default .pt-cache)"
    )
    g.add_argument("--no-cache", action="store_true", help="refit every map (the cache is still written)")
    g.add_argument("--verbose", "-v", action="store_true", help="Prefect's INFO logs on the console")
    if output_format:
        g.add_argument(
            "--output-format",
            choices=OUTPUT_FORMATS,
            default="mcap",
            help="mcap: the project's JSON layout (default); ros2: a rosbag2 folder of standard ROS 2 "
            "messages on the --profile's topics, for ros2 bag play",
        )
        g.add_argument(
            "--storage",
            choices=("mcap", "sqlite3"),
            default="mcap",
            help="the rosbag2 storage of --output-format ros2: mcap (default) or sqlite3 (.db3, "
            "what a Humble install plays without the mcap plugin)",
        )


def add_rerun_arguments(p, default_file: bool) -> None:
    g = p.add_argument_group("rerun")
    x = g.add_mutually_exclusive_group()
    x.add_argument(
        "--rerun",
        metavar="FILE.rrd",
        type=Path,
        help="write the recording here" + (" (default OUT/run.rrd)" if default_file else ""),
    )
    x.add_argument("--spawn", action="store_true", help="stream to a new local Rerun viewer")
    x.add_argument(
        "--connect",
        metavar="URL",
        nargs="?",
        const="rerun+http://127.0.0.1:9876/proxy",
        help="stream to a running viewer (default rerun+http://127.0.0.1:9876/proxy)",
    )
    if default_file:
        x.add_argument("--no-rerun", action="store_true", help="no recording")
    g.add_argument(
        "--rerun-rate",
        type=float,
        default=None,
        metavar="HZ",
        help="rate of the simulated robot's poses in the recording (default 100 Hz, the policy rate)",
    )


def add_runner_arguments(p) -> None:
    g = p.add_argument_group("scale-out")
    g.add_argument(
        "--task-runner",
        choices=("default", "threads", "dask"),
        default="default",
        help="default: each pair in a pool of single-threaded worker processes, one per core; threads: "
        "the pairs in threads of this process; dask: prefect-dask (LocalCluster or --dask-address)",
    )
    g.add_argument(
        "--dask-address",
        metavar="tcp://HOST:8786",
        help="an existing Dask scheduler (implies --task-runner dask; default $DASK_SCHEDULER_ADDRESS)",
    )
    g.add_argument(
        "--workers", type=int, help="worker processes, threads or LocalCluster processes (default: one per core)"
    )


def task_from_args(args):
    """The --task value as it travels: a built-in name, or a task file's table (self-contained)."""
    name = getattr(args, "task", None)
    if name is None or name in tasks.task_names():
        return name
    return tasks.resolve(name).to_json()


def _rotation(args):
    if args.no_rotation:
        return False
    return {"true": True, "false": False, "auto": "auto", None: None}[getattr(args, "rotation", None)]


def config_from_args(args) -> dict:
    """The PipelineConfig of the flags, validated (unknown or ill-typed options fail here, in one line).

    The named flags (``--keypoints``, ``-K``, ``--method``, ``-M``, ``--scale``, ``--rotation``,
    ``--seed``, ``--replay``) and the section flags (``--map.KEY``) fill the same sections; a
    section flag wins."""
    from ptcore.pipeline import PipelineConfig

    sections = getattr(args, "section_options", None) or {}
    if sections.get("generate"):
        raise ValueError(f"--generate.{next(iter(sections['generate']))}: only pt generate takes the generate section")
    kp, mp, po, rp = (dict(sections.get(k) or {"options": {}}) for k in ("keypoints", "map", "policy", "replay"))
    keypoints = {
        "method": kp.get("method", {"extract": "auto"}.get(args.keypoints, args.keypoints)),
        "options": {**dict(_kv(t) for t in args.keypoint_option), **kp["options"]},
    }
    flags = {
        "method": args.method,
        "scale": True if args.scale else None,
        "rotation": _rotation(args),
        "seed": args.seed,
    }
    map_ = {
        **{k: v for k, v in flags.items() if v is not None},
        **{k: v for k, v in mp.items() if k != "options"},
        "options": {**dict(_kv(t) for t in args.map_option), **mp["options"]},
    }
    replay = {"enabled": rp.get("enabled", bool(args.replay)), "options": rp["options"]}
    cfg = PipelineConfig(
        keypoints=keypoints,
        map=map_,
        policy=po,
        replay=replay,
        task=task_from_args(args),
        profile=str(Path(args.profile).resolve()) if getattr(args, "profile", None) else None,
        output_format=getattr(args, "output_format", "mcap"),
        output_storage=getattr(args, "storage", "mcap"),
    )
    if cfg.task is not None:  # the task's defaults merged with the flags must hold too
        cfg.for_task(tasks.resolve(cfg.task))
    return cfg.to_json()


def sink_from_args(args, default_file: Path | None = None):
    """The Rerun sink of the flags; a viewer that cannot be reached is a one-line error here, before any work."""
    from ptcore.viz.rerun_log import RerunSink, check_sink

    if getattr(args, "no_rerun", False):
        return None
    rate = getattr(args, "rerun_rate", None)
    if rate is not None and not rate > 0:
        raise ValueError(f"--rerun-rate: must be a positive number of Hz, got {rate:g}")
    sink = RerunSink.from_args(path=args.rerun or default_file, spawn=args.spawn, connect=args.connect, rate=rate)
    check_sink(sink)
    return sink


HEADERS = {
    "n_keypoints": "keypoints",
    "keypoint_rmse": "kp RMSE m",
    "det_positive_fraction": "det J>0",
    "position_std_max": "std max m",
    "velocity_var_mean": "vel var",
    "cache_hit": "cached map",
    "replay_success": "replay ok",
    "seconds": "s",
}


def print_table(rows: list[dict], columns: list[str], title: str = "") -> None:
    # rich is heavy: only a printed table needs it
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
