"""Constrained decoding: vocabulary index, state constraint, grammar constraint, mode registry."""

from __future__ import annotations

from gideon_cd.decoding.modes import MODES, check_mode, make_processors

__all__ = ["MODES", "check_mode", "make_processors"]
