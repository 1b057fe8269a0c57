"""Visualisation of runs: Rerun recordings (:mod:`ptcore.viz.rerun_log`)."""
