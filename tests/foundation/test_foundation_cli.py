"""The `quadscout` command: one registry of subcommands, all listed in --help, each with its own parser."""

from __future__ import annotations

import pytest

from quadscout import cli


def run(capsys, *argv: str) -> tuple[int, str]:
    try:
        code = cli.main(list(argv))
    except SystemExit as e:
        code = int(e.code or 0)
    out = capsys.readouterr()
    return code, out.out + out.err


def test_help_lists_every_subcommand_of_the_registry_once(capsys) -> None:
    names = cli.subcommands()
    assert len(names) == len(set(names)) >= 14
    assert {"up", "router", "echo", "hz", "list", "pub", "explore", "map"} <= set(names)
    code, text = run(capsys, "--help")
    assert code == 0
    listed = [line.split()[0] for line in text.split("COMMAND\n", 2)[-1].splitlines()
              if line.startswith("    ") and not line.startswith("      ")]
    assert listed == names
    assert run(capsys) == (0, text)  # no subcommand: the same help


@pytest.mark.parametrize("name", cli.subcommands())
def test_every_subcommand_parses_its_own_arguments(capsys, name: str) -> None:
    code, text = run(capsys, name, "--help")
    assert code == 0
    assert f"quadscout {name} " in text.splitlines()[0]  # its usage (map's is its two forms)
    code, text = run(capsys, name, "--no-such-option")
    assert code == 2 and f"quadscout {name}: error:" in text  # its own parser refused it


def test_an_unknown_subcommand_is_named(capsys) -> None:
    code, text = run(capsys, "fly-to-the-moon")
    assert code == 2 and "fly-to-the-moon" in text and "invalid choice" in text
