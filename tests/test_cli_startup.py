"""``cred --help`` and ``cred --version`` import nothing that plans (torch included); a named command's
parser is the same as in the full parser."""

from __future__ import annotations

import subprocess
import sys

import pytest

from credtorch.apps.cli import COMMAND_MODULES, _BUILT_IN, build_parser, named_command


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["--threads", "2", "--help"], ["nosuchcommand"]])
def test_help_and_version_do_not_import_torch(argv):
    code = ("import sys\nfrom credtorch.apps.cli import main\ntry:\n    main(%r)\nexcept SystemExit:\n    pass\n"
            "print('torch' in sys.modules)" % (argv,))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip().splitlines()[-1] == "False", out.stdout + out.stderr


def test_named_command_finds_the_subcommand():
    assert named_command(["--threads", "2", "run", "--map", "x"]) == "run"
    assert named_command(["--threads", "run"]) == ""  # 'run' is --threads' value here
    assert named_command(["--help"]) == ""
    assert named_command(["ask", "--help"]) == "ask"
    assert named_command(["maps", "build"]) == "maps"
    assert named_command(["rnu"]) == ""


def _options(parser, name: str) -> list:
    sub = next(a for a in parser._actions if a.dest == "command")
    return sorted(tuple(a.option_strings) or (a.dest,) for a in sub.choices[name]._actions)


@pytest.mark.parametrize("name", [*(n for n in _BUILT_IN if n != "maps"),
                                  *(n for g, n, _ in COMMAND_MODULES.values() if g == "cred")])
def test_a_named_command_has_the_options_of_the_full_parser(name):
    full = build_parser()
    assert _options(build_parser(name), name) == _options(full, name)
    assert len(_options(full, name)) > 1  # more than --help: the options are there
    light = build_parser("")
    assert _options(light, name) == [("-h", "--help")]


def test_the_maps_commands_have_their_options_when_maps_is_named():
    def maps_options(parser, name):
        sub = next(a for a in parser._actions if a.dest == "command").choices["maps"]
        msub = next(a for a in sub._actions if a.dest == "maps_command")
        return sorted(tuple(a.option_strings) or (a.dest,) for a in msub.choices[name]._actions)

    for name in ("list", "show", "build"):
        assert maps_options(build_parser("maps"), name) == maps_options(build_parser(), name)
    assert len(maps_options(build_parser("maps"), "build")) > 1
    assert maps_options(build_parser(""), "build") == [("-h", "--help")]
