"""The repository stands on its own (issue 22): installing it puts nothing generic at the top of
site-packages, no code reads a folder beside the clone (../shared) or a path of one machine, and every
command's --help explains every option."""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from quadscout import cli

from ..conftest import REPO

# --- the install namespace -------------------------------------------------------------------------------


def test_the_install_puts_no_top_level_common_or_services(tmp_path: Path) -> None:
    """From a directory outside the repository (so the checkout itself is not on sys.path), with this
    environment's installed quadscout: `common` and `services` are not importable; quadscout.common is, and
    it is the repository's common/ folder."""
    probe = ("import importlib.util as u, json, quadscout.common, quadscout.services.sim as s; print(json.dumps("
             "{'common': u.find_spec('common') is None, 'services': u.find_spec('services') is None, "
             "'at': quadscout.common.__file__, 'sim': s.__file__}))")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    res = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    found = json.loads(res.stdout)
    assert found["common"] and found["services"], f"a top-level package is installed: {found}"
    assert Path(found["at"]).resolve().parent == REPO / "common"
    assert Path(found["sim"]).resolve().parent == REPO / "services" / "sim"


def test_pyproject_installs_every_package_inside_quadscout() -> None:
    tool = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    packages = set(tool["packages"])
    assert all(p == "quadscout" or p.startswith("quadscout.") for p in packages), packages
    assert all(k.startswith("quadscout") for k in tool["package-dir"])
    # every package folder is listed (a service left out would be missing from a non-editable install)
    on_disk = {"quadscout", "quadscout.common", "quadscout.services"} | {
        f"quadscout.services.{p.parent.name}" for p in (REPO / "services").glob("*/__init__.py")}
    assert on_disk <= packages, sorted(on_disk - packages)


# --- nothing outside the clone -------------------------------------------------------------------------

SELF = Path(__file__).resolve().relative_to(REPO)
CODE_SUFFIXES = {".py", ".toml", ".yml", ".yaml", ".sh", ".cfg", ".ini", ".json"}
CODE_NAMES = {"Dockerfile", "Makefile"}
# a folder beside the clone (as a path, or a quoted path component), or the data that used to live there
OUTSIDE = re.compile(r"""\.\./shared|\bshared/(data|reference)\b|["']shared["']""")
MACHINE_PATH = re.compile(r"""["'](/work/|/home/|/root/|/Users/|/tmp/|/mnt/|[A-Za-z]:\\)""")


def code_files(root: Path) -> list[Path]:
    """The tracked code and config files (git ls-files), or every file when `root` is not a git checkout."""
    try:
        names = subprocess.run(["git", "ls-files"], cwd=root, capture_output=True, text=True, check=True,
                               timeout=30).stdout.splitlines()
        files = [root / n for n in names]
    except (subprocess.CalledProcessError, FileNotFoundError):
        files = [p for p in root.rglob("*") if p.is_file()]
    return [p for p in files if (p.suffix in CODE_SUFFIXES or p.name in CODE_NAMES) and p.is_file()]


def outside_references(root: Path) -> list[str]:
    """file:line of every code line that reads outside the repository: ../shared (in tests too) or, outside
    the tests, a quoted absolute path of one machine."""
    problems = []
    for path in code_files(root):
        rel = path.relative_to(root)
        if rel == SELF:  # this file names what it looks for
            continue
        is_test = rel.parts[0] == "tests"
        for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if OUTSIDE.search(line) or (not is_test and MACHINE_PATH.search(line)):
                problems.append(f"{rel}:{i}: {line.strip()}")
    return problems


def test_no_code_reads_outside_the_repository() -> None:
    assert outside_references(REPO) == []


def test_the_checker_finds_each_kind_of_outside_reference(tmp_path: Path) -> None:
    files = {
        "services/x/main.py": 'DATA = Path(__file__).parents[3] / "shared" / "data"\nLOG = "../shared/data/a.clf"\n',
        "quadscout/y.py": 'OUT = "/work/exp9/runs"\nTMP = "/tmp/x"\nOK = "runs/x"  # a relative path\n',
        "tests/test_z.py": 'ok = "/tmp/in a test is fine"\nbad = "../shared/data/intel.clf"\n',
        "benchmarks/b.py": 'fine = "docs/architecture.md"  # the contract: ARCHITECTURE.md\n',
        "docs/notes.md": "../shared is only words in a page\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    found = sorted(p.split(": ", 1)[0] for p in outside_references(tmp_path))
    assert found == ["quadscout/y.py:1", "quadscout/y.py:2", "services/x/main.py:1", "services/x/main.py:2",
                     "tests/test_z.py:2"]


# --- --help everywhere ---------------------------------------------------------------------------------


CUT_WORDS = {"the", "a", "an", "of", "and", "or", "to", "with", "for", "in", "on", "by", "from"}


class ParsedSignal(Exception):  # noqa: N818 - a signal, not an error
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser


def parser_of(name: str, monkeypatch) -> argparse.ArgumentParser:
    """The parser subcommand `name` builds (caught as it parses, before it runs anything)."""

    def capture(self, *args, **kwargs):
        raise ParsedSignal(self)

    with monkeypatch.context() as m:
        m.setattr(argparse.ArgumentParser, "parse_args", capture)
        with pytest.raises(ParsedSignal) as e:
            cli.main([name, "--help"])
    return e.value.parser


def all_parsers(p: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    out = [p]
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sub in a.choices.values():
                out += all_parsers(sub)
    return out


@pytest.mark.parametrize("name", cli.subcommands())
def test_every_option_of_every_command_has_a_help_text(name: str, monkeypatch) -> None:
    for p in all_parsers(parser_of(name, monkeypatch)):
        silent = [a.option_strings[0] if a.option_strings else a.dest for a in p._actions
                  if not isinstance(a, argparse._HelpAction | argparse._SubParsersAction) and not a.help]
        assert silent == [], f"{p.prog}: no help text for {silent}"
        if p.description:  # not a line cut from a docstring mid-sentence ("… over a CARMEN log, the")
            words = p.description.rstrip().split()
            assert not words[-1].endswith((",", ";", "(")) and words[-1].lower() not in CUT_WORDS, p.description


def test_explore_help_lists_the_maps(capsys) -> None:
    from quadscout.preflight import map_names

    with pytest.raises(SystemExit):
        cli.main(["explore", "--help"])
    out = " ".join(capsys.readouterr().out.split())  # argparse wraps the list
    assert f"maps in maps/: {', '.join(map_names())}" in out
    assert "counted from 0" in out  # --start's convention, said where it is typed


def test_slam_log_help_has_its_whole_description(capsys) -> None:
    with pytest.raises(SystemExit):
        cli.main(["slam-log", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "over a CARMEN log, the log's odometry as a motion prior it does not have to trust" in out
    assert "which starts at the first scan's odometry pose)." in out
    assert out.rstrip().split("positional arguments:")[0].rstrip().endswith("the pose graph corrected.")
