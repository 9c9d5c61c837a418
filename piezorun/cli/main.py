"""piezorun command line: the root group, assembled from one module per command.

Conventions every command follows: help texts are plain text (no Rich markup, so ``[measurement]``
and ``[default: ...]`` read as written), ``-h`` is ``--help``, ``--version``, shell completion
(``--install-completion``, ``--show-completion``). Results go to stdout; progress, warnings and
errors to stderr. An error is one line ``error: ...`` and exit 2, whether Typer found it in the
arguments or the library in the input; no traceback.
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Sequence
from typing import Annotated, Any, Optional

import typer
from typer.core import TyperGroup

from .. import __version__
from . import check, compare, diagnose, export, inspect, run, simulate, sweep, view
from .choices import NOUNS

try:  # typer >= 0.2x carries its own click; its exceptions derive from TyperException
    from typer import TyperException as _ClickError
except ImportError:  # pragma: no cover - older typer on the real click
    from click import ClickException as _ClickError


def _one_line(exc: Any) -> str:
    """A usage error as one line: ``--scenario: unknown scenario 'x' (choose from ...)``."""
    msg = " ".join(exc.format_message().split())
    param = getattr(exc, "param", None)
    ctx = getattr(exc, "ctx", None)
    if param is not None and str(getattr(exc, "message", "")).strip():
        name = "/".join(getattr(param, "opts", ()) or ()) or (param.human_readable_name or param.name or "")
        raw = " ".join(str(getattr(exc, "message", msg)).split()).removeprefix("Value error, ")
        choice = re.match(r"'(.*)' is not one of (.*)\.$", raw)
        if choice and param.name in NOUNS:
            choices = choice.group(2).replace("'", "")
            raw = f"unknown {NOUNS[param.name]} {choice.group(1)!r} (choose from {choices})"
        msg = f"{name}: {raw}" if name else raw
    hint = f" (see {ctx.command_path} -h)" if ctx is not None else ""
    return f"error: {msg}{hint}"


def _quiet_stdout() -> None:
    """A reader closed the pipe (``piezorun inspect F | head``): discard the rest, as Unix tools do."""
    try:
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # io.UnsupportedOperation is both OSError and ValueError
        pass   # no file descriptor (in-process callers): nothing is flushed to a pipe later


class PiezorunGroup(TyperGroup):
    """The root group: one error style, broken pipes end quietly, library refusals are one line."""

    def main(self, args: Sequence[str] | None = None, prog_name: str | None = None, complete_var: str | None = None,
             standalone_mode: bool = True, **extra: Any) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except _ClickError as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":
                exc.show()
            else:
                typer.echo(_one_line(exc), err=True)
            sys.exit(getattr(exc, "exit_code", 2))
        except typer.Abort:
            typer.echo("interrupted", err=True)
            sys.exit(130)
        sys.exit(rv if isinstance(rv, int) else 0)

    def invoke(self, ctx: typer.Context) -> Any:
        try:
            return super().invoke(ctx)
        except BrokenPipeError:
            _quiet_stdout()
            raise typer.Exit(0)
        except _busy_errors() as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2)


def _busy_errors() -> tuple[type[BaseException], ...]:
    """Refusals of the output folder's lock (io.outdir, where present): bad input, one line."""
    try:
        from ..io.outdir import OutputBusyError
    except ImportError:
        return ()
    return (OutputBusyError,)


def _plain_usage() -> None:
    """Usage lines as Unix tools write them: a required argument as NAME (this typer writes
    ``{NAME}``, read as a brace choice), an optional one as [NAME], and a list argument's type as
    its element's (``FILE... <path>``, not ``<list[Path]>``). Patched on typer's argument class,
    guarded: a typer without these hooks keeps its own rendering."""
    from typer.core import TyperArgument

    if hasattr(TyperArgument, "_usage_display_name"):
        def usage(self) -> str:
            name = self.display_name_raw if self.required else f"[{self.display_name_raw}]"
            return name + ("..." if self.nargs != 1 and not self.display_name_raw.endswith("...") else "")

        TyperArgument._usage_display_name = usage
    from typer.core import TyperOption

    def element_type(shown):
        def display(self, ctx) -> str | None:
            text = shown(self, ctx)
            m = re.fullmatch(r"<list\[(.+)\]>", text or "")
            inner = m.group(1) if m else ""
            return (f"<{inner.lower()}>" if inner.isidentifier() else f"<{inner}>") if m else text

        return display

    for cls in (TyperArgument, TyperOption):
        shown = getattr(cls, "display_type_rich", None)
        if shown is not None:
            cls.display_type_rich = element_type(shown)


_plain_usage()


def _version(value: bool) -> None:
    if value:
        typer.echo(f"piezorun {__version__}")
        raise typer.Exit()


app = typer.Typer(
    cls=PiezorunGroup,
    help="Batch experiment runner for piezoelectric nanopositioner tracking control.\n\n"
         "Exit codes: 0 done; 1 a check failed (run: a Table 4 claim FAILed; compare: the tables differ); "
         "2 bad input, one line on stderr; 130 interrupted. Results on stdout; progress, warnings and errors "
         "on stderr.",
    no_args_is_help=True,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
    pretty_exceptions_enable=False,
)


@app.callback()
def _root(
    ctx: typer.Context,
    version: Annotated[
        Optional[bool], typer.Option("--version", callback=_version, is_eager=True, help="print the version and exit")
    ] = None,
) -> None:
    """piezorun: simulate, run and diagnose piezo nanopositioner control experiments."""
    import gc

    # a command's gc.freeze (common.loaded) ends with it, also when the CLI is called in-process
    ctx.call_on_close(gc.unfreeze)


for _module in (check, run, view, inspect, compare, simulate, diagnose, sweep, export):
    app.add_typer(_module.app)


def main() -> None:
    """Console entry point (``piezorun``)."""
    app(prog_name="piezorun")
