"""``pt episode info FILE...`` and ``pt episode validate FILE...``: inspect episode MCAP files."""

from __future__ import annotations

from pathlib import Path

NAME = "episode"


def add_parser(subparsers):
    p = subparsers.add_parser(NAME, help="inspect or validate episode MCAP files")
    sub = p.add_subparsers(dest="episode_command", metavar="ACTION", required=True)
    info = sub.add_parser("info", help="topics, message counts, time span and metadata")
    info.add_argument("files", type=Path, nargs="+", metavar="FILE")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.add_argument("--full", action="store_true", help="print metadata values in full (default: shortened)")
    info.set_defaults(func=run)
    val = sub.add_parser("validate", help="check every message against its JSON schema, then read the episode")
    val.add_argument("files", type=Path, nargs="+", metavar="FILE")
    val.add_argument("--max-errors", type=int, default=20)
    val.set_defaults(func=run)
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    if args.episode_command == "info":
        return _info(args)
    return _validate(args)


def _short(value, full: bool, width: int = 96) -> str:
    import json

    text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
    return text if full or len(text) <= width else text[: width - 3] + "..."


def _info(args) -> int:
    import json

    from ptcore.episodes.inspect import summarize

    for k, path in enumerate(args.files):
        s = summarize(path)
        if args.json:
            print(json.dumps(s, indent=2, sort_keys=True))
            continue
        if k:
            print()
        meta = dict(s["metadata"])
        role, task = meta.pop("role", "?"), meta.pop("task", "?")
        print(f"{s['path']}  ({s['size_bytes'] / 1e3:.1f} kB, {s['messages']} messages, library {s['header'].get('library')!r})")
        print(f"role: {role}   task: {task}")
        if s["start"] is not None:
            print(f"time: {s['start']:.3f} .. {s['end']:.3f} s  (span {s['end'] - s['start']:.3f} s)")
        print("topics:")
        width = max((len(t) for t in s["topics"]), default=5)
        for topic, t in s["topics"].items():
            span = t["end"] - t["start"]
            rate = f"{(t['count'] - 1) / span:7.1f} Hz" if t["count"] > 1 and span > 0 else " " * 10
            print(f"  {topic:<{width}}  {t['schema']:<26} {t['count']:>7} msgs  {t['start']:8.3f} .. {t['end']:8.3f} s  "
                  f"{rate}  {t['bytes'] / 1e3:9.1f} kB")
        print("metadata (episode):")
        for key in sorted(meta):
            print(f"  {key}: {_short(meta[key], args.full)}")
    return 0


def _validate(args) -> int:
    from ptcore.episodes.inspect import validate_file

    bad = 0
    for path in args.files:
        n, problems = validate_file(path, max_errors=args.max_errors)
        if problems:
            bad += 1
            print(f"{path}: INVALID ({n} messages checked)")
            for p in problems:
                print(f"  {p}")
        else:
            print(f"{path}: OK ({n} messages valid)")
    return 1 if bad else 0
