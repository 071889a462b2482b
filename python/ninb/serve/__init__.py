"""``ninb serve``: an HTTP JSON service with a warm model (install the ``ninb[serve]`` extra).

    ninb serve --model bandai-small --host 127.0.0.1 --port 8000

Endpoints: ``GET /health``, ``GET /v1/model``, ``POST /v1/inbetween``, ``POST /v1/jobs``,
``GET|DELETE /v1/jobs/{id}``, ``GET /v1/schema/keyframes``; OpenAPI at ``/openapi.json``.
"""

from __future__ import annotations

from .config import ServeConfig

__all__ = ["ServeConfig", "create_app", "run_server"]


def create_app(*args, **kwargs):
    """See :func:`ninb.serve.app.create_app` (imported lazily: it needs fastapi)."""
    from .app import create_app as _create

    return _create(*args, **kwargs)


def run_server(*args, **kwargs) -> int:
    """See :func:`ninb.serve.server.run_server`."""
    from .server import run_server as _run

    return _run(*args, **kwargs)
