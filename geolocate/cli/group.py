"""The command groups' shared behaviour: library errors become one line and an exit code.

The library never knows the CLI: an :class:`~geolocate.errors.InvalidOption` names the
setting by its library field (``n_max``) and a :class:`~geolocate.errors.NotReady` names
the step to run (``cells build``). Here, where the command line is known, the field
becomes the flag the user typed (``--n-max``) and the step the command to run.
"""

import errno
from typing import Any

import psycopg
import typer
from rich.console import Console
from rich.markup import escape
from sqlalchemy.exc import DBAPIError
from typer._click.exceptions import NoArgsIsHelpError, UsageError
from typer.core import TyperGroup

from geolocate.cli import deprecated
from geolocate.database import lost_connection
from geolocate.errors import GeolocateError, InvalidOption, NotReady

err_console = Console(stderr=True)
_LEAF = "geolocate.command"


class Group(TyperGroup):
    """Every group of the tool (root and subgroups): records the command it runs, and at
    the root turns a GeolocateError into one line on stderr and its exit code."""

    def resolve_command(self, ctx: Any, args: list[str]) -> Any:
        name, command, rest = super().resolve_command(ctx, args)
        ctx.meta[_LEAF] = command
        return name, command, deprecated.rewrite(" ".join([*_path(ctx), name or ""]), rest)

    def invoke(self, ctx: Any) -> Any:
        if ctx.parent is not None:
            return super().invoke(ctx)
        try:
            return super().invoke(ctx)
        except GeolocateError as exc:
            _error(message(exc, ctx.meta.get(_LEAF)))
            raise typer.Exit(exc.exit_code) from None
        except (DBAPIError, psycopg.Error) as exc:
            # The server went away mid-job (stopped, crashed, network): every stage resumes
            # from what it committed, so the advice is to re-run, not a traceback.
            reason = lost_connection(exc)
            if reason is None:
                raise
            _error(f"the database connection was lost: {reason}; re-run the command, it resumes")
            raise typer.Exit(1) from None
        except OSError as exc:
            # A full, read-only or forbidden filesystem: the file and the remedy, not a
            # traceback (what a stage committed before stays committed).
            advice = _FILESYSTEM.get(exc.errno or 0)
            if advice is None:
                raise
            where = f"{exc.filename}: " if exc.filename else ""
            _error(f"{where}{exc.strerror}: {advice}, then re-run the command")
            raise typer.Exit(1) from None
        except UsageError as exc:  # a bad option value: one line too, exit code 2
            if isinstance(exc, NoArgsIsHelpError):
                raise
            where = exc.ctx.command_path if exc.ctx is not None else ctx.command_path
            line = exc.format_message().replace("Value error, ", "").rstrip(".")
            _error(f"{line} (`{where} -h` lists the options)")
            raise typer.Exit(exc.exit_code) from None


_FILESYSTEM = {
    errno.ENOSPC: "free space on that filesystem (or choose another --data-dir)",
    errno.EDQUOT: "free space within your quota (or choose another --data-dir)",
    errno.EROFS: "the filesystem is mounted read-only: choose a writable --data-dir",
    errno.EACCES: "you may not write there: fix its permissions or choose another --data-dir",
}


def _error(line: str) -> None:
    # escape: a message may hold brackets ("[longitude, latitude]") that rich reads as markup
    err_console.print(f"[bold red]error:[/] {escape(line)}", highlight=False, soft_wrap=True)


def _path(ctx: Any) -> list[str]:
    """The subcommand names from below the root down to ``ctx`` ("cells" for cells build)."""
    names = []
    while ctx is not None and ctx.parent is not None:
        names.append(ctx.info_name)
        ctx = ctx.parent
    return names[::-1]


def message(exc: GeolocateError, command: Any) -> str:
    """The error's line in the words of the command line."""
    if isinstance(exc, InvalidOption):
        return exc.render(flag_of(command, exc.field))
    if isinstance(exc, NotReady) and exc.step:
        target = f" -c {exc.collection}" if exc.collection else ""
        return f"{exc.detail}: run `geolocate {exc.step}{target}` first"
    return str(exc)


def flag_of(command: Any, field: str) -> str:
    """The longest flag of the command's option for ``field`` — named so, or spelt
    ``--field-name`` — else the field itself."""
    spelt = "--" + field.replace("_", "-")
    for param in getattr(command, "params", []):
        if getattr(param, "param_type_name", "") != "option":
            continue
        if param.name == field or spelt in param.opts:
            return str(max(param.opts, key=len))
    return field
