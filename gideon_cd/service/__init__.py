"""The HTTP planning service (``gideon-cd serve``): FastAPI app, limits, and ways to run it.

Importing this package imports FastAPI; the CLI does so only inside ``serve``.
"""

from __future__ import annotations

from gideon_cd.service.app import ServiceConfig, create_app
from gideon_cd.service.server import BackgroundServer, uvicorn_server

__all__ = ["BackgroundServer", "ServiceConfig", "create_app", "uvicorn_server"]
