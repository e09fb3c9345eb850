"""Every command of both CLIs (``glovelabel``, ``hpe-train``): ``--help`` exits 0 and reads well.

Help prose must re-flow to the terminal: a paragraph hard-wrapped in the source would show its
source line breaks at every width. So each prose paragraph of a command's help is checked at 80 and
120 columns (its lines break only where the next word would not fit) and, like each option's help
and each subcommand's summary in its group's listing, on a single line at a width where nothing
needs to wrap. Examples (indented paragraphs of a docstring) must keep their lines.
"""

from __future__ import annotations

import re

import pytest
from typer.main import get_command
from typer.testing import CliRunner

from glovelabel.cli import app as glovelabel_app
from hpe_train.cli import app as hpe_train_app

APPS = {"glovelabel": glovelabel_app, "hpe-train": hpe_train_app}
WIDE = 1000  # columns at which no help text needs to wrap


def _walk(command, path=()):
    yield path, command
    for name, sub in getattr(command, "commands", {}).items():
        yield from _walk(sub, (*path, name))


COMMANDS = [(cli, path, cmd) for cli, app in APPS.items() for path, cmd in _walk(get_command(app))]
IDS = [" ".join((cli, *path)) for cli, path, _ in COMMANDS]


def _help(cli: str, path: tuple[str, ...], width: int) -> list[str]:
    """``--help`` of a command rendered at ``width`` columns, as lines without panel borders."""
    res = CliRunner().invoke(APPS[cli], [*path, "--help"], env={"COLUMNS": str(width)})
    assert res.exit_code == 0, res.output
    return [re.sub(r"[│╭╮╰╯─]", " ", line).strip() for line in res.output.splitlines()]


def _norm(text: str) -> str:
    return " ".join(text.split())


def _paragraphs(cmd) -> tuple[list[str], list[str]]:
    """The command's help as (prose paragraphs, example lines)."""
    prose, examples = [], []
    for p in re.split(r"\n[ \t]*\n", cmd.help or ""):
        if p.startswith((" ", "\t")):
            examples += [line.strip() for line in p.splitlines() if line.strip()]
        elif p.strip():
            prose.append(p)
    return prose, examples


def _find_paragraph(lines: list[str], paragraph: str) -> list[str] | None:
    """The consecutive lines that render ``paragraph``, or None."""
    want = _norm(paragraph)
    for i, line in enumerate(lines):
        if not line or not want.startswith(line):
            continue
        got = []
        for line in lines[i:]:
            got.append(line)
            text = " ".join(got)
            if len(text) >= len(want):
                break
        if " ".join(got) == want:
            return got
    return None


@pytest.mark.parametrize("width", [80, 120])
@pytest.mark.parametrize("cli, path, cmd", COMMANDS, ids=IDS)
def test_help_paragraphs_reflow_to_the_width(cli, path, cmd, width):
    lines = _help(cli, path, width)
    prose, examples = _paragraphs(cmd)
    text_width = width - 2  # typer pads the command's help by one column on each side
    for paragraph in prose:
        got = _find_paragraph(lines, paragraph)
        assert got is not None, f"paragraph not rendered as a block of whole lines: {paragraph!r}"
        for line, nxt in zip(got, got[1:], strict=False):
            assert len(line) + 1 + len(nxt.split()[0]) > text_width, (
                f"line broken before it is full (hard-wrapped source?): {line!r} / {nxt!r}")
    for example in examples:
        assert example in lines, f"example line not kept whole: {example!r}"


@pytest.mark.parametrize("cli, path, cmd", COMMANDS, ids=IDS)
def test_help_texts_are_single_lines_when_nothing_wraps(cli, path, cmd):
    lines = [_norm(line) for line in _help(cli, path, WIDE)]

    def on_one_line(text: str) -> bool:
        return any(_norm(text) in line for line in lines)

    for paragraph in _paragraphs(cmd)[0]:
        assert on_one_line(paragraph), f"hard-wrapped paragraph: {paragraph!r}"
    for param in cmd.params:
        assert on_one_line(param.help), f"{param.name}: hard-wrapped help {param.help!r}"
    for name, sub in getattr(cmd, "commands", {}).items():
        summary = _paragraphs(sub)[0][0]
        assert on_one_line(summary), f"{name}: summary hard-wrapped in the group's listing: {summary!r}"


@pytest.mark.parametrize("cli, path, cmd", COMMANDS, ids=IDS)
def test_every_option_and_argument_has_help(cli, path, cmd):
    assert cmd.help and cmd.help.strip(), "command without help"
    for param in cmd.params:
        assert getattr(param, "help", None) and param.help.strip(), f"{param.name} has no help text"


def test_the_walk_sees_every_command():
    names = set(IDS)
    for expected in ("glovelabel ingest", "glovelabel seed", "glovelabel validate", "hpe-train seg train",
                     "hpe-train pose loo", "hpe-train import-msra", "hpe-train synth-msra", "hpe-train fit",
                     "hpe-train demo", "glovelabel review"):
        assert expected in names
    assert len(IDS) == 9 + 17  # 8 glovelabel commands + root; hpe-train: root, 5 commands, 2 groups of 5 and 4


def test_reflow_keeps_paragraphs_and_examples():
    from glovelabel.cliutil import reflow

    doc = """First line
    continues here.

    Second paragraph,
    two lines.

        example --one
        example --two
    """
    assert reflow(doc) == ("First line continues here.\n\nSecond paragraph, two lines.\n\n"
                           "    example --one\n    example --two")
    assert reflow(None) is None
