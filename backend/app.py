"""The pit wall's FastAPI application: REST under ``/api``, telemetry on ``/ws``, the page at ``/``.

The lifespan starts the session's autonomy runtime (on the application's event loop), the telemetry
broadcaster and, if given, the viser 3D view; at shutdown it stops them in reverse order (the runtime's
staged shutdown sends the safe stop). While it runs, the interpreter's thread switch interval is
:data:`SWITCH_INTERVAL_S`. OpenAPI documentation is at ``/docs``.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from autonomy.config import Settings
from backend.auth import Token, resolve_token
from backend.routes import as_state, health, laps, missions, params, sim, tracks, vehicle, ws
from backend.session import ParamsInvalid, Session, SessionError
from backend.telemetry import Broadcaster

log = logging.getLogger(__name__)

FRONTEND_DIR = Path(__file__).resolve().parent.parent / "frontend"
SWITCH_INTERVAL_S = 0.001
"""While the app runs, a thread (viser's drawing, the sync endpoints' pool) holds the GIL at most this long
when the event loop wants it [s] (Python's default is 5 ms, a quarter of a control period)."""


def create_app(
    settings: Settings,
    session: Session,
    *,
    token: Token | None = None,
    viz: Any = None,
) -> FastAPI:
    """The application around ``session``.

    Args:
        settings: the settings (server section: token, ws_rate_hz).
        session: the session whose runtime the lifespan starts and stops.
        token: the bearer token for changing requests (default: :func:`backend.auth.resolve_token`).
        viz: a started-on-lifespan 3D view with ``start(loop)``, ``stop()``, ``port`` and
            ``client_count()`` (:class:`backend.viz.Viz`), or None.

    Returns:
        The FastAPI app; ``app.state`` holds ``session``, ``broadcaster``, ``token`` and ``viz``.
    """
    broadcaster = Broadcaster(session, settings.server.ws_rate_hz)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(switch_interval, SWITCH_INTERVAL_S))
        try:
            await session.start()
            broadcaster.start()
            if viz is not None:
                import asyncio

                viz.start(asyncio.get_running_loop())
            try:
                yield
            finally:
                if viz is not None:
                    viz.stop()
                await broadcaster.stop()
                await session.stop()
        finally:
            sys.setswitchinterval(switch_interval)

    app = FastAPI(
        title="FSD pit wall",
        version="0.1.0",
        description="Mission control of the FSD autonomy stack: missions, AS state, simulation, telemetry, "
        "parameters. Requests that change something need `Authorization: Bearer <token>`.",
        lifespan=lifespan,
    )
    app.state.session = session
    app.state.broadcaster = broadcaster
    app.state.token = token if token is not None else resolve_token(settings.server.token)
    app.state.viz = viz

    @app.exception_handler(ParamsInvalid)
    async def _params_invalid(_: Request, exc: ParamsInvalid) -> JSONResponse:
        detail = [
            {"loc": ["body", "changes", path], "msg": msg, "type": "value_error"}
            for path, msg in exc.errors.items()
        ]
        return JSONResponse(status_code=422, content={"detail": detail})

    @app.exception_handler(SessionError)
    async def _session_error(_: Request, exc: SessionError) -> JSONResponse:
        return JSONResponse(status_code=exc.status, content={"detail": str(exc)})

    for module in (missions, as_state, sim, vehicle, laps, tracks, params, health, ws):
        app.include_router(module.router)
    if FRONTEND_DIR.is_dir():
        app.mount("/", StaticFiles(directory=FRONTEND_DIR, html=True), name="frontend")
    return app
