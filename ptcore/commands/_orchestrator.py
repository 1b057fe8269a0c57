"""The orchestrator the pipeline commands hand their work to (:mod:`ptcore.orchestrators`)."""

from __future__ import annotations

from ptcore.orchestrators import GROUP, orchestrator

__all__ = ["GROUP", "orchestrator"]
