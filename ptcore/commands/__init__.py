"""Sub-commands of ``pt``: one module each, discovered by :mod:`ptcore.cli`."""
