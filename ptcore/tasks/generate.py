"""The ``generate`` section of a task (its scene distribution and gate) lives in :mod:`ptcore.configs.generate`
with the other sections; its names are kept here for the earlier imports."""

from ptcore.configs.generate import GenerateConfig, SceneDistribution

__all__ = ["SceneDistribution", "GenerateConfig"]
