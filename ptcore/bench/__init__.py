"""Benchmarks run by ``pt bench NAME``; see :mod:`ptcore.commands.bench`."""
