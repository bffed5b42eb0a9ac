"""``mrfpos serve``: the operator page (start a set-up, watch it live, apply it, history)."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import InputError
from ._common import checked


def serve_command(
    db: Path = typer.Option(Path("mrfpos.sqlite"), "--db", help="The set-up records database."),
    machine: Path = typer.Option(
        None, "--machine", help="The machine file set-ups run on (without it: history only)."
    ),
    jobs: Path = typer.Option(
        None, "--jobs", help="The folder of job files (with a [setup] table) and their inputs."
    ),
    out: Path = typer.Option(
        None, "--out", help="Where set-ups started here write (default: setups/ beside --db)."
    ),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on."),
    port: int = typer.Option(
        8600, "--port", help="Port to listen on.", callback=checked(count="port")
    ),
    token: str = typer.Option(
        None,
        "--token",
        envvar="MRFPOS_SERVE_TOKEN",
        help="Token every request needs (required for a non-loopback --host; or the "
        "environment's MRFPOS_SERVE_TOKEN, kept out of the process list).",
    ),
) -> None:
    """The operator page: start a set-up, watch it live, apply it, find it again."""
    from ..serve import ServeConfig, serve

    if machine is not None and not machine.is_file():
        raise InputError(f"--machine {machine}: no such file")
    if jobs is not None and not jobs.is_dir():
        raise InputError(f"--jobs {jobs}: not a folder")
    if not db.parent.resolve().is_dir():
        raise InputError(f"--db {db}: its folder does not exist")
    serve(
        ServeConfig(db=db, machine=machine, jobs=jobs, out=out, host=host, port=port, token=token)
    )


def register(app: typer.Typer) -> None:
    app.command("serve")(serve_command)
