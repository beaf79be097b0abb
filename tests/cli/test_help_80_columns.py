"""Every `--help`, and the tables of `import` and `info`, read whole at 80 columns: in a terminal
80 wide and in a log file (stdout to a pipe, no terminal at all). Nothing is cut with an
ellipsis, no option name or default is shortened, docstrings are reflowed rather than broken
where their source lines end, and flags show no value placeholder."""

from __future__ import annotations

import pytest
import typer

from cli.app import app
from tests.fixtures.cli_process import run_in_terminal, run_piped
from tests.fixtures.sources import write_comma_clip, write_udacity_recording

WIDTH = 80
TEXT_WIDTH = WIDTH - 2  # click's help width at 80 columns
GROUP = typer.main.get_command(app)
COMMANDS = sorted(GROUP.commands)
MODES = {"terminal": run_in_terminal, "log": run_piped}
# Two Comma clips whose names differ only at the end, as the Comma research set's do.
CLIPS = ("2016-04-20--12-34-56", "2016-04-20--13-01-02")


def _help(mode: str, *args: str) -> str:
    ran = MODES[mode](*args, "--help")
    assert ran.code == 0, ran.out + ran.err
    return ran.out


def _assert_whole(text: str) -> None:
    lines = text.splitlines()
    assert max(len(line.rstrip()) for line in lines) <= WIDTH, text
    assert "…" not in text, text


def _description(text: str) -> list[list[str]]:
    """The paragraphs between the usage line and the first section heading."""
    body = text.split("\n\n", 1)[1].split("\nArguments:")[0].split("\nOptions:")[0]
    return [p.splitlines() for p in body.strip("\n").split("\n\n")]


def _filled(paragraph: list[str]) -> bool:
    """Filled greedily: no line could have taken the next line's first word."""
    for line, after in zip(paragraph, paragraph[1:], strict=False):
        if after.strip().startswith("Example:"):
            continue
        if len(line.rstrip()) + 1 + len(after.split()[0]) <= TEXT_WIDTH:
            return False
    return True


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_reads_whole_at_80_columns(command, mode):
    args = [command] if command else []
    text = _help(mode, *args)
    _assert_whole(text)
    assert "<bool>" not in text
    cmd = GROUP.commands[command] if command else GROUP
    for param in cmd.params:
        for name in (*param.opts, *param.secondary_opts):
            if name.startswith("--"):
                assert name in text.split(), f"{name} not shown whole"
    assert all(_filled(p) for p in _description(text)), text


def test_command_list_gives_each_first_sentence_whole():
    text = " ".join(_help("log").split())
    for name, cmd in GROUP.commands.items():
        first = " ".join(cmd.help.split("\n\n")[0].split()).split(". ")[0]
        assert f"{name} {first}" in text, name


def test_defaults_are_short_and_examples_are_lines_of_their_own():
    curate = _help("log", "curate")
    assert "[default: 0.1333]" in curate and "--night-threshold <float>" in curate
    assert "[default: all]" in _help("log", "ablate")
    simulate = _help("terminal", "simulate")
    assert sum(line.startswith("  Example: atn-data") for line in simulate.splitlines()) == 2


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """Two Comma clips with near-identical names and a Udacity lap, imported."""
    root = tmp_path_factory.mktemp("sources")
    for name in CLIPS:
        write_comma_clip(root / "comma", name=name, frames=10)
    write_udacity_recording(root / "udacity" / "suburb-test-1", rows=4)
    return root


@pytest.mark.parametrize("mode", MODES)
def test_import_table_names_every_clip_whole(recordings, tmp_path, mode):
    sources = (recordings / "comma", recordings / "udacity")
    ran = MODES[mode]("-q", "import", *sources, "--out", "rec", cwd=tmp_path)  # a short path
    assert ran.code == 0, ran.out + ran.err
    _assert_whole(ran.out)
    rows = [line.split() for line in ran.out.splitlines()]
    for clip in (*CLIPS, "suburb-test-1"):
        assert any(row[:1] == [clip] for row in rows), ran.out


@pytest.mark.parametrize("mode", MODES)
def test_info_table_shows_topics_and_schemas_whole(recordings, tmp_path, mode):
    run_piped("-q", "import", recordings / "udacity", "--out", tmp_path / "rec")
    ran = MODES[mode]("info", "rec/suburb-test-1.mcap", cwd=tmp_path)
    assert ran.code == 0, ran.out
    _assert_whole(ran.out.replace("…\n", "\n"))  # a sha256 prefix is marked as one
    cells = ran.out.split()
    for topic in ("/camera/front", "/camera/left", "/vehicle/kinematics", "/vehicle/steering"):
        assert topic in cells, ran.out
    assert {"foxglove.CompressedImage", "atn_data.VehicleKinematics"} <= set(cells)
