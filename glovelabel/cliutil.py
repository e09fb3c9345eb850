"""Shared CLI plumbing: commands' help re-flows to the terminal; user errors become one line on
stderr and exit code 2."""

from __future__ import annotations

import inspect
import re
import sys
from typing import Callable, TypeVar

import typer
from rich.console import Console

from glovelabel.errors import GloveLabelError, os_error_message

err_console = Console(stderr=True, highlight=False, soft_wrap=True)

F = TypeVar("F", bound=Callable[..., None])


def reflow(doc: str | None) -> str | None:
    """A docstring as help text: each prose paragraph joined into one line, so that rich wraps it
    at the terminal's width instead of at the source's line breaks. A paragraph indented deeper
    than the docstring's text (an example command) keeps its lines (typer prints them at the left
    margin, one per line)."""
    if not doc:
        return doc
    paragraphs = re.split(r"\n[ \t]*\n", inspect.cleandoc(doc))
    return "\n\n".join(p if p.startswith((" ", "\t")) else " ".join(p.split()) for p in paragraphs)


def command(app: typer.Typer, name: str) -> Callable[[F], F]:
    """``app.command(name)`` with the help taken from the function's docstring through :func:`reflow`."""

    def register(function: F) -> F:
        app.command(name, help=reflow(function.__doc__))(function)
        return function

    return register


def print_error(message: str) -> None:
    """Print ``error: message`` on one line of stderr."""
    err_console.print(f"[bold red]error:[/] {' '.join(str(message).split())}", markup=True)


def fail(message: str, code: int = 2) -> typer.Exit:
    """Print ``error: message`` and exit with ``code`` (use as ``raise fail(...)``)."""
    print_error(message)
    return typer.Exit(code)


def run_app(app: typer.Typer, argv: list[str] | None = None) -> int:
    """Run a typer app; :class:`GloveLabelError` becomes one line and exit code 2.

    So does an OS error no writer turned into one (permission denied, read-only or full disk,
    a path through a file): the safety net under the writers' own handling, which also
    removes their temporary files. Usage errors are handled by typer itself (usage line, exit
    code 2).
    """
    try:
        app(args=argv)
    except SystemExit as e:
        code = e.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except GloveLabelError as e:
        print_error(str(e))
        return 2
    except OSError as e:
        print_error(os_error_message(e))
        return 2
    except KeyboardInterrupt:
        print_error("interrupted")
        return 130
    return 0


def main_for(app: typer.Typer) -> None:
    sys.exit(run_app(app))
