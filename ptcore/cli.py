"""The ``pt`` command line.

Every module in :mod:`ptcore.commands` that defines ``NAME`` and ``add_parser(subparsers)`` is a
sub-command; ``add_parser`` must call ``parser.set_defaults(func=run)`` with ``run(args) -> int``.
Commands import their heavy dependencies inside ``run`` so that ``pt --help`` stays fast. Other
installed packages add commands through the entry-point group ``ptcore.commands``. Options of the
pipeline sections (``--map.KEY VALUE``, ``--policy.KEY``, ``--replay.KEY``, ``--keypoint.KEY``)
are collected from what argparse leaves over and validated by :mod:`ptcore.configs`.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import pkgutil
import sys

from ptcore import __version__, commands


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (the usage is one ``--help`` away)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="pt", description="Policy transportation pipeline.")
    parser.add_argument("--version", action="version", version=f"pt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        if hasattr(module, "add_parser"):
            module.add_parser(sub)
    # commands provided by other installed packages: entry points "ptcore.commands" naming a module
    # with the same NAME / add_parser contract
    for ep in importlib.metadata.entry_points(group="ptcore.commands"):
        if ep.name not in sub.choices:
            module = ep.load()
            if hasattr(module, "add_parser"):
                module.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if not getattr(args, "func", None):
        if extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        parser.print_help()
        return 2
    try:
        if extra:
            if not hasattr(args, "keypoint_option"):  # only the pipeline commands take section options
                raise ValueError(f"{extra[0]}: unknown option")
            from ptcore.commands._pipeline_args import parse_section_flags

            args.section_options = parse_section_flags(extra)
        return int(args.func(args) or 0)
    except (ValueError, OSError, ImportError) as exc:
        print(f"pt {args.command}: error: {one_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"pt {args.command}: interrupted", file=sys.stderr)
        return 130


def one_line(exc: BaseException) -> str:
    """The error as one line: an OSError as ``<file>: <reason>``, anything else its message."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        text = f"{exc.filename}: {exc.strerror}"
    elif isinstance(exc, ImportError):
        text = f"{exc} (a dependency is missing: run scripts/setup.sh)"
    else:
        text = str(exc) or type(exc).__name__
    return " ".join(text.split())


if __name__ == "__main__":
    sys.exit(main())
