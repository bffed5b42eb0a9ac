"""``mrfpos history``: the set-up records (every ``setup``, applied, refused or failed)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from ..errors import InputError
from ._common import checked, console, emit_json

#: What ``history --json`` gives of each set-up (CONTRACTS.md: at least these).
_KEYS = (
    "id",
    "started",
    "finished",
    "workpiece",
    "controller",
    "outcome",
    "reason",
    "step",
    "exit_code",
    "within_tolerance",
    "pose",
    "std",
    "offsets_before",
    "offsets",
    "offsets_after",
    "warnings",
    "seconds",
    "out",
)


def history_command(
    db: Path = typer.Option(Path("mrfpos.sqlite"), "--db", help="The set-up records database."),
    workpiece: str = typer.Option(None, "--workpiece", "-w", help="Only this part."),
    outcome: str = typer.Option(
        None, "--outcome", help="Only these outcomes: applied, located, refused, failed, running."
    ),
    since: str = typer.Option(None, "--since", help="Started on or after (ISO date or time)."),
    until: str = typer.Option(None, "--until", help="Started on or before (ISO date or time)."),
    limit: int = typer.Option(
        None, "--limit", help="At most this many.", callback=checked(count="records")
    ),
    as_json: bool = typer.Option(False, "--json", help="Print the records as JSON on stdout."),
) -> None:
    """Every set-up from the records database, newest first."""
    from ..workflow.records import SetupRecords

    if not db.is_file():
        raise InputError(f"{db}: no set-up records database (mrfpos setup --db writes one)")
    outs = [o.strip() for o in outcome.split(",")] if outcome else None
    with SetupRecords(db) as records:
        rows = records.list(
            workpiece=workpiece, outcome=outs, since=since, until=until, limit=limit
        )
    if as_json:
        emit_json([{k: r.get(k) for k in _KEYS} for r in rows])
        return
    table = Table(title=f"set-ups in {db}")
    for col in ("id", "started", "part", "outcome", "s", "x, y, z (mm)", "reason"):
        table.add_column(col)
    for r in rows:
        pose = r.get("pose")
        xyz = ", ".join(f"{v:.4f}" for v in pose[:3]) if pose else ""
        secs = f"{r['seconds']:.1f}" if r.get("seconds") is not None else ""
        table.add_row(
            str(r["id"]),
            r["started"][:19],
            r["workpiece"],
            r["outcome"],
            secs,
            xyz,
            r.get("reason") or "",
        )
    console.print(table)


def register(app: typer.Typer) -> None:
    app.command("history")(history_command)
