"""What every command does the same way: --version, the list of commands, results on stdout and
logs on stderr, numbers with units, and --help examples that run as written."""

from __future__ import annotations

import importlib
import pathlib
import subprocess
import sys
import tomllib

import pytest

import obik_vision

from .helpers import CLI_MODULES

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
