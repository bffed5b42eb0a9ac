"""The operator page (``mrfpos serve``): start a set-up, watch it live, apply it, find it again.

A small FastAPI (Starlette) application over the set-up records (:mod:`mrfpos.workflow.records`)
with one static page of plain JavaScript that draws the frames, the overlays and the probe
points on canvases; nothing is loaded from another server (the shop PC may be offline). Each
set-up is a child process, ``mrfpos setup ... --db DB``, that writes its record and live events
as it goes (:mod:`.runner`); the page streams the events as server-sent events. What keeps it
safe is in :mod:`.safety`; what the operator does about a refusal is :mod:`.advice`.

It sits on top, beside the command line: it imports workflow, report and the domains, never
the simulator.
"""

from __future__ import annotations

import sys

from .app import ServeConfig, create_app, machine_controller
from .safety import check_bind

__all__ = ["ServeConfig", "create_app", "machine_controller", "serve"]


def serve(config: ServeConfig) -> None:
    """Run the page until interrupted (uvicorn, one process)."""
    import uvicorn

    check_bind(config.host, config.token)
    app = create_app(config)
    host = f"[{config.host}]" if ":" in config.host else config.host
    print(f"mrfpos serve: http://{host}:{config.port}/", file=sys.stderr)
    uvicorn.run(app, host=config.host, port=config.port, log_level="warning", access_log=False)
