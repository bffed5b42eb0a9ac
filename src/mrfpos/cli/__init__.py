"""The ``mrfpos`` command line: one typer app, each command a thin wrapper.

Every module in this package that defines ``register(app)`` adds its commands; new
parts of the package add a module here and nothing else. Exit status: 0 on success,
2 for bad input (one line naming the file, key or value), 1 for anything else.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import sys

import typer

from .._io import Terminated, input_guard
from .._version import __version__
from ..errors import InputError

app = typer.Typer(
    name="mrfpos",
    help="Workpiece self-positioning for magnetorheological finishing (MRF).",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"mrfpos {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Workpiece self-positioning for magnetorheological finishing (MRF)."""


for _info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
    if not _info.name.startswith("_"):
        _module = importlib.import_module(f"{__name__}.{_info.name}")
        if hasattr(_module, "register"):
            _module.register(app)


def _is_click_error(exc: BaseException) -> bool:
    """Click's own errors (usage, bad parameter), whether typer vendors click or not."""
    return hasattr(exc, "show") and isinstance(getattr(exc, "exit_code", None), int)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns (and, as a script, exits with) the status."""
    command = typer.main.get_command(app)
    try:
        # Without standalone mode click returns typer.Exit's code instead of exiting.
        # Within the guard no output may be written onto an input of the command.
        with input_guard():
            rv = command.main(args=argv, prog_name="mrfpos", standalone_mode=False)
    except InputError as exc:
        print(f"mrfpos: error: {exc}", file=sys.stderr)
        return 2
    except typer.Abort:
        print("mrfpos: aborted", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("mrfpos: interrupted", file=sys.stderr)
        return 130
    except Terminated as exc:  # SIGTERM or SIGHUP while a set of outputs was written
        print(f"mrfpos: interrupted (signal {exc.signum})", file=sys.stderr)
        return 128 + exc.signum
    except Exception as exc:  # the CLI's last line of defence
        if _is_click_error(exc):
            if type(exc).__name__ == "NoArgsIsHelpError":
                exc.show()  # type: ignore[attr-defined]  # prints the help
                return 0
            ctx = getattr(exc, "ctx", None)
            hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
            print(f"mrfpos: error: {' '.join(message.split())}{hint}", file=sys.stderr)
            return int(exc.exit_code)  # type: ignore[attr-defined]
        if os.environ.get("MRFPOS_DEBUG"):
            raise
        print(
            f"mrfpos: internal error: {type(exc).__name__}: {exc} "
            "(set MRFPOS_DEBUG=1 for a traceback)",
            file=sys.stderr,
        )
        return 1
    return rv if isinstance(rv, int) and not isinstance(rv, bool) else 0


def _entry() -> None:
    sys.exit(main())


if __name__ == "__main__":  # pragma: no cover
    _entry()
