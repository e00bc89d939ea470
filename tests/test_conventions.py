"""What every command does the same way: --version, the list of commands, results on stdout and
logs on stderr, numbers with units, and --help examples that run as written."""

from __future__ import annotations

import importlib
import logging
import math
import pathlib
import re
import shlex
import subprocess
import sys
import tomllib

import pytest

import obik_vision
from obik_vision.cli.common import as_stage, joint_figures, print_result

from .helpers import CLI_MODULES, one_error_line, run_cli

REPO = pathlib.Path(__file__).resolve().parents[1]


def _parser(prog: str):
    return importlib.import_module(CLI_MODULES[prog]).build_parser()


def test_the_commands_are_the_packages_scripts():
    scripts = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    assert {name: target.split(":")[0] for name, target in scripts.items()} == CLI_MODULES


@pytest.mark.parametrize("prog", sorted(CLI_MODULES))
def test_every_command_says_its_version(prog, capsys):
    with pytest.raises(SystemExit) as stop:
        _parser(prog).parse_args(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out == f"{prog} {obik_vision.__version__}\n"


def test_python_m_obik_vision_lists_every_command_with_one_line():
    proc = subprocess.run([sys.executable, "-m", "obik_vision"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith(f"obik-vision {obik_vision.__version__}: ")
    listed = {ln.split()[0]: ln.split(None, 1)[1] for ln in lines if ln.startswith("  obik-")}
    assert sorted(listed) == sorted(CLI_MODULES)
    assert listed["obik-run"] == "the whole product in one command, from a pipeline file"


def _examples(prog: str) -> list[list[str]]:
    """The example command lines of ``prog --help``: the indented lines that start with a command
    (a trailing backslash continues one; ``#`` starts a comment), split as a shell would."""
    text = re.sub(r"\\\n\s*", " ", _parser(prog).format_help())
    return [
        shlex.split(line, comments=True)
        for line in text.splitlines()
        if line.startswith("    ") and line.split()[0] in CLI_MODULES
    ]


def _parses(words: list[str]) -> None:
    try:
        _parser(words[0]).parse_args(words[1:])
    except SystemExit as exc:  # argparse's way to refuse a command line
        raise AssertionError(f"{shlex.join(words)}: refused by {words[0]}'s parser") from exc


@pytest.mark.parametrize("prog", sorted(CLI_MODULES))
def test_every_help_example_parses_as_written(prog, capsys):
    examples = _examples(prog)
    assert examples, f"{prog} --help shows no example"
    for words in examples:
        _parses(words)
    assert capsys.readouterr().err == ""


def test_the_old_servo_example_is_refused_with_the_way_to_write_it():
    with pytest.raises(AssertionError):  # the example the issue found: argparse reads -0.785 as an option
        _parses("obik-servo m.json --scene paper-2r --start 0.785,0.785 --goal -0.785,-0.785 --out s".split())
    proc = run_cli(
        "obik-servo", "m.json", "--scene", "paper-2r", "--start=0,0", "--goal", "-0.785,-0.785", "--out", "s"
    )
    assert "write --goal=-0.785,-0.785 (a value starting with a minus reads as an option)" in one_error_line(
        proc, "obik-servo"
    )


def test_joint_figures_carry_units_and_wrap_errors():
    names, types = ["shoulder", "jib"], ["revolute", "prismatic"]
    assert joint_figures(names, types, [0.000506, 0.0123]) == "shoulder 0.03 deg, jib 12.30 mm"
    assert joint_figures(names, types, [-2 * math.pi - 0.00628, 0.0], wrap=True) == "shoulder -0.36 deg, jib 0.00 mm"
    assert joint_figures(names[:1], types[:1], [math.pi], wrap=True) == "shoulder 180.00 deg"
    assert joint_figures(names[:1], types[:1], [-math.pi], wrap=True) == "shoulder 180.00 deg"  # (-180, 180]


def test_a_result_goes_to_stdout_and_in_a_stage_of_obik_run_to_the_log(capsys, caplog):
    log = logging.getLogger("obik_vision.test")
    print_result(log, "wrote %s: %d frames", "f", 3)
    with caplog.at_level(logging.INFO, logger="obik_vision.test"), as_stage():
        print_result(log, "wrote %s: %d frames", "g", 4)
    assert capsys.readouterr().out == "wrote f: 3 frames\n"
    assert caplog.messages == ["wrote g: 4 frames"]


@pytest.mark.slow
def test_the_demo_examples_run_as_written(tmp_path):
    """The help examples of the demo's chain, run as written in a fresh folder (the recording
    made small and the servo short by options appended after the example's own), each printing
    its result on stdout, one line with units, and its log on stderr."""
    chain = {
        "obik-record": ["--frames", "20", "--width", "160", "--height", "120"],
        "obik-gt-tracks": [],
        "obik-identify": [],
        "obik-servo": ["--seconds", "1"],
    }
    for prog, small in chain.items():
        words = _examples(prog)[0]
        proc = run_cli(*words, *small, cwd=tmp_path)
        assert proc.returncode == 0, (words, proc.stderr)
        (line,) = proc.stdout.splitlines()
        assert "[" not in line and "wrote" not in proc.stderr, (line, proc.stderr)
    assert re.fullmatch(
        r"wrote runs/servo: final error \(simulator's joints\): shoulder -?\d+\.\d\d deg, elbow -?\d+\.\d\d deg; "
        r"driven: .+ by \w+, .+ by \w+",
        line,
    ), line
