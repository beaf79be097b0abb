"""`--help` that reads whole in an 80-column terminal and in a log file.

Typer's rich help lays options out as a six-column table inside a box: at 80 columns it cuts
option names and defaults with an ellipsis and keeps the docstrings' hard line breaks. The
plain click layout (`rich_markup_mode=None`) lists each option with its help beside or under it,
at min(terminal, 80) - 2 columns, terminal or not. On top of it this module: reflows paragraphs
without breaking at hyphens (so `--side-cameras` stays whole), keeps every `Example:` on a line
of its own, shows float defaults short (20/150 as 0.1333) and lists each command with its whole
first sentence instead of one cut with "...".
"""

from __future__ import annotations

import re
import textwrap
from typing import Any

import typer
from typer.core import TyperGroup

EXAMPLE = "Example:"
HANGING = "    "  # continuation of an example that does not fit on one line
# "[default: 10]" and "[required]" after an option's help stay on one line: their spaces are
# held by a stand-in while filling.
_TAIL = re.compile(r"\[[^\[\]\n]{1,40}\]$")
_HELD = "\x00"


def _blocks(paragraph: str) -> list[str]:
    """A paragraph's runs of text to fill; each `Example:` line starts a run of its own."""
    runs: list[list[str]] = []
    for line in paragraph.splitlines():
        if not runs or line.lstrip().startswith(EXAMPLE):
            runs.append([])
        runs[-1].append(line.strip())
    return [" ".join(r) for r in runs]


def wrap(text: str, width: int, indent: str = "") -> list[str]:
    """Fill `text` to `width`: paragraphs reflowed, never broken inside a word or at a hyphen;
    a paragraph after a `\\b` line is kept as written (click's convention)."""
    out: list[str] = []
    for paragraph in text.strip("\n").split("\n\n"):
        if out:
            out.append("")
        if paragraph.startswith("\b"):
            out += [indent + line for line in paragraph.splitlines()[1:]]
            continue
        for block in _blocks(paragraph):
            rest = indent + (HANGING if block.startswith(EXAMPLE) else "")
            block = _TAIL.sub(lambda m: m.group().replace(" ", _HELD), block)
            lines = textwrap.wrap(
                block,
                width,
                initial_indent=indent,
                subsequent_indent=rest,
                break_on_hyphens=False,
                break_long_words=False,
            )
            out += [line.replace(_HELD, " ") for line in lines] or [""]
    return out


class HelpFormatter(typer.Context.formatter_class):
    """click's formatter with `wrap` for prose and for the right column of option lists."""

    def write_text(self, text: str) -> None:
        indent = " " * self.current_indent
        self.write("\n".join(wrap(text, self.width, indent)) + "\n")

    def write_dl(self, rows: Any, col_max: int = 30, col_spacing: int = 2) -> None:
        rows = list(rows)
        first_col = min(max((len(r[0]) for r in rows), default=0), col_max) + col_spacing
        margin = " " * (self.current_indent + first_col)
        for first, second in rows:
            self.write(f"{'':>{self.current_indent}}{first}")
            if not second:
                self.write("\n")
                continue
            if len(first) <= first_col - col_spacing:
                self.write(" " * (first_col - len(first)))
            else:
                self.write("\n" + margin)
            lines = wrap(second, max(self.width - first_col - 2, 10))
            self.write(lines[0] + "\n")
            self.write("".join(f"{margin}{line}\n" if line else "\n" for line in lines[1:]))


class Context(typer.Context):
    formatter_class = HelpFormatter


class ShortFloat(float):
    """A float default as --help shows it: four significant digits (the value is unchanged;
    click converts defaults to plain floats before a command sees them)."""

    def __str__(self) -> str:
        return f"{self:.4g}"


def first_sentence(help_text: str | None) -> str:
    """The first sentence of a command's help, whole, for the command list."""
    first = " ".join((help_text or "").split("\n\n")[0].split())
    end = first.find(". ")
    return first if end < 0 else first[: end + 1]


class Group(TyperGroup):
    """The `atn-data` group: its commands format help with `HelpFormatter`."""

    context_class = Context

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        for command in self.commands.values():
            command.context_class = Context
            command.short_help = command.short_help or first_sentence(command.help)
            for param in command.params:
                if type(param.default) is float:
                    param.default = ShortFloat(param.default)
