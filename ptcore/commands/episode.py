"""``pt episode info FILE...``, ``pt episode validate FILE...``: inspect recordings (MCAP files, rosbag2
folders of mcap or sqlite3 storage, ROS 1 bags); ``pt episode convert IN OUT``: any of them to the
project's MCAP."""

from __future__ import annotations

import json
import sys
from pathlib import Path

NAME = "episode"


def add_parser(subparsers):
    p = subparsers.add_parser(NAME, help="inspect, validate or convert episodes (MCAP, rosbag2, ROS 1 bags)")
    sub = p.add_subparsers(dest="episode_command", metavar="ACTION", required=True)
    info = sub.add_parser("info", help="topics, encodings, the role each topic gets, counts, time span and metadata")
    info.add_argument("files", type=Path, nargs="+", metavar="FILE")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.add_argument("--full", action="store_true", help="print metadata values in full (default: shortened)")
    info.add_argument(
        "--profile", type=Path, metavar="FILE.toml", help="recording profile: which topic holds which role"
    )
    info.add_argument(
        "--profile-out",
        type=Path,
        metavar="FILE.toml",
        help="write the roles the reader gives the topics as a starter profile (one FILE only)",
    )
    info.set_defaults(func=run)
    val = sub.add_parser(
        "validate", help="check CRCs, every message against its schema, then read the episode strictly"
    )
    val.add_argument("files", type=Path, nargs="+", metavar="FILE")
    val.add_argument("--max-errors", type=int, default=20)
    val.add_argument(
        "--profile", type=Path, metavar="FILE.toml", help="recording profile: which topic holds which role"
    )
    val.set_defaults(func=run)
    conv = sub.add_parser(
        "convert",
        help="a recording (MCAP, rosbag2 folder of mcap or sqlite3 storage, ROS 1 .bag) "
        "to the project's MCAP: the roles' topics only, the profile applied",
    )
    conv.add_argument("input", type=Path, metavar="IN")
    conv.add_argument("output", type=Path, metavar="OUT.mcap")
    conv.add_argument(
        "--profile", type=Path, metavar="FILE.toml", help="recording profile: which topic holds which role"
    )
    conv.add_argument("--overwrite", action="store_true", help="replace OUT.mcap if it exists")
    conv.set_defaults(func=run)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ptcore.episodes import as_profile

    try:
        args.profile_obj = as_profile(args.profile)
    except ValueError as exc:
        print(f"pt episode: error: {exc}", file=sys.stderr)
        return 2
    if args.episode_command == "info":
        return _info(args)
    if args.episode_command == "convert":
        return _convert(args)
    return _validate(args)


def _short(value, full: bool, width: int = 96) -> str:
    text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    return text if full or len(text) <= width else text[: width - 3] + "..."


def _info(args) -> int:
    from ptcore.episodes.inspect import guess_profile, summarize
    from ptcore.io import atomic_write_text

    out = getattr(args, "profile_out", None)
    if out is not None:
        if len(args.files) != 1:
            print("pt episode: error: --profile-out: give exactly one FILE", file=sys.stderr)
            return 2
        if out.exists():
            print(f"pt episode: error: {out}: exists (refusing to overwrite a profile)", file=sys.stderr)
            return 2
        if any(out.resolve() == f.resolve() for f in args.files):
            print(f"pt episode: error: {out}: is an input of this run", file=sys.stderr)
            return 2
    rc = 0
    for k, path in enumerate(args.files):
        s = summarize(path, args.profile_obj)
        if args.json:
            print(json.dumps(s, indent=2, sort_keys=True))
            rc = rc or (1 if s["roles_error"] else 0)
            continue
        if k:
            print()
        meta = dict(s["metadata"])
        role, task = meta.pop("role", "?"), meta.pop("task", "?")
        short = {
            "rosbag2 folder (mcap storage)": "rosbag2",
            "rosbag2 recording (sqlite3 storage)": "rosbag2 sqlite3",
            "ROS 1 bag": "ROS 1 bag",
        }.get(s["container"])
        kind = (
            "" if short is None else f"{short}, " if short == "ROS 1 bag" else f"{short}, {len(s['files'])} file(s), "
        )
        print(
            f"{s['path']}  ({kind}{s['size_bytes'] / 1e3:.1f} kB, {s['messages']} messages, "
            f"library {s['header'].get('library')!r})"
        )
        print(f"role: {role}   task: {task}")
        if s["start"] is not None:
            print(f"time: {s['start']:.3f} .. {s['end']:.3f} s  (span {s['end'] - s['start']:.3f} s)")
        print("topics:")
        width = max((len(t) for t in s["topics"]), default=5)
        swidth = max((len(t["schema"]) for t in s["topics"].values()), default=6)
        for topic, t in s["topics"].items():
            span = t["end"] - t["start"]
            rate = f"{(t['count'] - 1) / span:7.1f} Hz" if t["count"] > 1 and span > 0 else " " * 10
            role_text = f"role {t['role']}" if t["role"] else "skipped (no role: never decoded)"
            print(
                f"  {topic:<{width}}  {t['schema']:<{swidth}} {t['encoding']:<8} {t['count']:>7} msgs  "
                f"{t['start']:8.3f} .. {t['end']:8.3f} s  {rate}  {t['bytes'] / 1e3:9.1f} kB  {role_text}"
            )
        for r, why in s["notes"].items():
            print(f"  note: {r}: {why}")
        if s["roles_error"]:
            print(f"  error: {s['roles_error']}")
            print(f"pt episode: error: {s['roles_error']}", file=sys.stderr)
            rc = 1
        print("metadata (episode):")
        for key in sorted(meta):
            print(f"  {key}: {_short(meta[key], args.full)}")
    if out is not None and not rc:
        try:
            text = guess_profile(args.files[0], args.profile_obj)
            atomic_write_text(out, text, overwrite=False)
        except (ValueError, OSError) as exc:
            print(f"pt episode: error: {' '.join(str(exc).split())}", file=sys.stderr)
            return 2
        print(f"wrote {out} (a starter profile: check the roles and base_frame)")
    return rc


def _validate(args) -> int:
    from ptcore.episodes.inspect import validate_file

    bad = 0
    for path in args.files:
        n, problems = validate_file(path, max_errors=args.max_errors, profile=args.profile_obj)
        if problems:
            bad += 1
            print(f"{path}: INVALID ({n} messages checked)")
            for p in problems:
                print(f"  {p}")
        else:
            print(f"{path}: OK ({n} messages valid)")
    return 1 if bad else 0


def _convert(args) -> int:
    """Read IN as the pipeline does (roles, profile, base frame, strict checks), write it as the project's MCAP."""
    from ptcore.commands._outputs import guard
    from ptcore.episodes import read_episode, write_episode
    from ptcore.episodes.sources import open_source

    if not args.input.exists():
        raise FileNotFoundError(f"{args.input}: no such recording")
    outputs = guard([args.input, args.profile], [(args.output, "file", "OUT")], args.overwrite)
    source = open_source(args.input)
    ep = read_episode(args.input, profile=args.profile_obj)
    ep.metadata["converted_from"] = {"path": args.input.name, "container": source.container}
    with outputs.file(args.output, option="OUT") as tmp:
        write_episode(tmp, ep, overwrite=True, protect=[args.input])
    parts = [
        f"{len(ep)} poses" if ep.stamps is not None else "no labels",
        f"{len(ep.cameras)} camera frame(s)",
        f"{len(ep.point_clouds)} point cloud(s)",
        f"{len(ep.keypoints)} keypoint set(s)",
    ]
    print(f"{args.output}: {ep.role} ({ep.task}) from {source.container} {args.input}: {', '.join(parts)}")
    return 0
