"""The orchestrator the pipeline commands hand their work to (:mod:`ptcore.pipeline.orchestrators`)."""

from __future__ import annotations

from ptcore.pipeline.orchestrators import GROUP, orchestrator

__all__ = ["GROUP", "orchestrator"]
