"""``pt bench NAME``: benchmarks, one module each in :mod:`ptcore.bench`.

A benchmark module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import importlib
import pkgutil

NAME = "bench"


def add_parser(subparsers):
    from ptcore import bench

    parser = subparsers.add_parser(NAME, help="run a benchmark (medians, machine info)")
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for info in sorted(pkgutil.iter_modules(bench.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{bench.__name__}.{info.name}")
        p = sub.add_parser(module.NAME, help=module.HELP)
        module.add_arguments(p)
        p.set_defaults(func=module.run)
    return parser
