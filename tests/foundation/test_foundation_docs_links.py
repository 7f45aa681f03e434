"""The docs stand on their own: no paths of the machine they were written on, no broken relative links, every
`quadscout` subcommand in the README's one command table, every runtime dependency named in the README, and
every page under docs/ reachable by a link.

Each check is a function of a repository root that returns its findings, so the checks are tested twice: on
this repository (no findings) and on small repositories built in tmp_path with the defect each one is for.
"""

from __future__ import annotations

import argparse
import re
import tomllib
from pathlib import Path
from urllib.parse import unquote

from quadscout import cli

from ..conftest import REPO

# Where a machine's own paths start; a doc must name files relative to the repository instead.
MACHINE_PATH = re.compile(r"(?<![\w.~/-])/(?:work|tmp|home|root)/")
URL = re.compile(r"\b[a-z][a-z0-9+.-]*://\S+", re.IGNORECASE)
FENCE = re.compile(r"^\s*(```|~~~)")
INLINE_CODE = re.compile(r"`[^`\n]*`")
# [text](target "title") and ![alt](target); reference definitions [label]: target; HTML src/href.
INLINE_LINK = re.compile(r"!?\[[^\]\n]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_LINK = re.compile(r"^\s{0,3}\[[^\]\n]+\]:\s*<?(\S+?)>?(?:\s+.*)?$")
HTML_LINK = re.compile(r"""\b(?:src|href)\s*=\s*["']([^"']+)["']""", re.IGNORECASE)
COMMAND_TABLE_HEADING = "## The command line"


def doc_files(root: Path) -> list[Path]:
    """The markdown a reader of the repository meets: README.md, CHANGELOG.md, maps/README.md, docs/**/*.md."""
    files = [root / "README.md", root / "CHANGELOG.md", root / "maps" / "README.md"]
    files += sorted((root / "docs").rglob("*.md"))
    return [f for f in files if f.is_file()]


def pages_that_must_be_linked(root: Path) -> list[Path]:
    return sorted((root / "docs").glob("*.md")) + sorted((root / "docs" / "benchmarks").glob("*.md"))


def prose_lines(path: Path) -> list[tuple[int, str, bool]]:
    """(line number, text, inside a fenced code block) for every line of a markdown file."""
    out, fenced = [], False
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            out.append((n, line, True))
            continue
        out.append((n, line, fenced))
    return out


def link_targets(path: Path) -> list[tuple[int, str]]:
    """Every link target written in the file's prose (not in code), with its line number."""
    found = []
    for n, line, fenced in prose_lines(path):
        if fenced:
            continue
        text = INLINE_CODE.sub("", line)
        for rx in (INLINE_LINK, HTML_LINK):
            found += [(n, m.group(1)) for m in rx.finditer(text)]
        m = REFERENCE_LINK.match(text)
        if m:
            found.append((n, m.group(1)))
    return found


def resolve_link(root: Path, source: Path, target: str) -> Path | None:
    """The repository file a relative link points at, or None for a web link, a mail link or an anchor."""
    if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE) or target.startswith("#"):
        return None
    target = unquote(target.split("#", 1)[0].split("?", 1)[0])
    if not target:
        return None
    base = root if target.startswith("/") else source.parent
    return (base / target.lstrip("/")).resolve()


def machine_paths(root: Path) -> list[str]:
    """Absolute paths of a machine (/work/, /tmp/, /home/, /root/) anywhere in the docs, code blocks included."""
    problems = []
    for path in doc_files(root):
        for n, line, _ in prose_lines(path):
            for m in MACHINE_PATH.finditer(URL.sub("", line)):
                problems.append(f"{path.relative_to(root)}:{n}: absolute machine path "
                                f"{line[m.start():m.start() + 30].split()[0]!r}: write it relative to the repository")
    return problems


def broken_links(root: Path) -> list[str]:
    """Relative links and images that point at no file, or out of the repository."""
    problems, root = [], root.resolve()
    for path in doc_files(root):
        for n, target in link_targets(path):
            resolved = resolve_link(root, path, target)
            if resolved is None:
                continue
            where = f"{path.relative_to(root)}:{n}: link {target!r}"
            if not resolved.is_relative_to(root):
                problems.append(f"{where} leaves the repository")
            elif not resolved.exists():
                problems.append(f"{where} points at nothing ({resolved.relative_to(root)} does not exist)")
    return problems


def unlinked_pages(root: Path) -> list[str]:
    """docs/*.md and docs/benchmarks/*.md that no other doc links to."""
    root = root.resolve()
    linked: set[Path] = set()
    for path in doc_files(root):
        for _, target in link_targets(path):
            resolved = resolve_link(root, path, target)
            if resolved is not None and resolved != path.resolve():
                linked.add(resolved)
    return [f"{page.relative_to(root)} is linked from no other doc (README.md or docs/)"
            for page in pages_that_must_be_linked(root) if page.resolve() not in linked]


def command_table(readme: Path) -> list[list[str]]:
    """The tables under the README's command-line heading, each as its rows (a split table gives two)."""
    lines = readme.read_text(encoding="utf-8").splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == COMMAND_TABLE_HEADING)
    except StopIteration:
        return []
    tables: list[list[str]] = []
    previous_was_row = False
    for line in lines[start + 1:]:
        if line.startswith("## "):
            break
        is_row = line.lstrip().startswith("|")
        if is_row and not previous_was_row:
            tables.append([])
        if is_row:
            tables[-1].append(line)
        previous_was_row = is_row
    return tables


def missing_subcommands(root: Path, subcommands: list[str]) -> list[str]:
    """Subcommands with no row in the README's command table, and a table that is not one table."""
    tables = command_table(root / "README.md")
    if not tables:
        return [f"README.md has no table under {COMMAND_TABLE_HEADING!r}"]
    problems = []
    if len(tables) > 1:
        problems.append(f"README.md's command table is split into {len(tables)} tables (a blank line or text "
                        "between its rows): make it one table")
    first_cells = [row.strip().strip("|").split(" | ")[0] for row in tables[0]]
    for name in subcommands:
        rx = re.compile(rf"quadscout {re.escape(name)}(?![\w-])")
        if not any(rx.search(cell) for cell in first_cells):
            problems.append(f"`quadscout {name}` has no row in README.md's command table")
    return problems


def unnamed_dependencies(root: Path) -> list[str]:
    """Runtime dependencies of pyproject.toml that README.md does not name."""
    project = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    readme = (root / "README.md").read_text(encoding="utf-8").lower()
    names = [re.split(r"[\s<>=!~;\[]", dep, maxsplit=1)[0] for dep in project.get("dependencies", [])]
    return [f"README.md does not name the runtime dependency {name!r} (pyproject.toml)"
            for name in names if name.lower() not in readme]


def cli_subcommands() -> list[str]:
    """The subcommands the `quadscout` parser registers, read from the parser itself."""
    parser = cli.build_parser()
    subparsers = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    assert len(subparsers) == 1, "the quadscout parser should have one set of subcommands"
    return sorted(subparsers[0].choices)


# --- the repository itself ---------------------------------------------------------------------------------

def test_docs_name_no_machine_paths() -> None:
    assert machine_paths(REPO) == []


def test_docs_links_point_at_files_in_the_repository() -> None:
    assert broken_links(REPO) == []


def test_every_doc_page_is_linked_from_another() -> None:
    assert unlinked_pages(REPO) == []


def test_readme_command_table_has_every_subcommand() -> None:
    names = cli_subcommands()
    assert {"up", "explore", "echo", "view"} <= set(names), names  # the parser was read, not an empty list
    assert missing_subcommands(REPO, names) == []


def test_readme_names_every_runtime_dependency() -> None:
    assert unnamed_dependencies(REPO) == []


# --- the checks catch what they are for ----------------------------------------------------------------------

def make_repo(root: Path, files: dict[str, str]) -> Path:
    base = {
        "README.md": "# r\n\nSee [arch](docs/arch.md).\n\n## The command line\n\n| command | what |\n|---|---|\n"
                     "| `quadscout up` | start |\n| `quadscout echo KEY` | print |\n\n## More\n",
        "docs/arch.md": "# arch\n\n[back](../README.md), ![pic](pic.png)\n",
        "docs/pic.png": "",
        "pyproject.toml": '[project]\nname = "r"\ndependencies = ["numpy>=1", "tomli-w>=1,<2"]\n',
    }
    base["README.md"] += "Needs numpy and tomli-w.\n"
    for name, text in {**base, **files}.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    return root


def test_the_checks_pass_a_clean_repository(tmp_path: Path) -> None:
    root = make_repo(tmp_path, {})
    assert machine_paths(root) == []
    assert broken_links(root) == []
    assert unlinked_pages(root) == []
    assert missing_subcommands(root, ["up", "echo"]) == []
    assert unnamed_dependencies(root) == []


def test_a_machine_path_is_found_in_prose_and_in_code(tmp_path: Path) -> None:
    root = make_repo(tmp_path, {"docs/arch.md": "# arch\n\n[back](../README.md) ![pic](pic.png)\n"
                                                "Run in /work/exp9.\n\n```\nls /tmp/x\n```\n"
                                                "A web page https://example.org/home/page is fine.\n"})
    problems = machine_paths(root)
    assert [p.split(":")[1] for p in problems] == ["4", "7"], problems


def test_a_broken_link_and_a_link_out_of_the_repository_are_found(tmp_path: Path) -> None:
    root = make_repo(tmp_path, {"docs/arch.md": "# arch\n\n[back](../README.md) ![pic](pic.png)\n"
                                                "[gone](missing.md), ![old](img/old.png), [out](../../elsewhere.md)\n"
                                                "[web](https://example.org/x.md), [here](#arch), `[code](no.md)`\n"})
    problems = broken_links(root)
    assert len(problems) == 3, problems
    assert any("missing.md" in p for p in problems) and any("old.png" in p for p in problems)
    assert any("leaves the repository" in p for p in problems)


def test_a_page_nobody_links_is_found(tmp_path: Path) -> None:
    root = make_repo(tmp_path, {"docs/benchmarks/orphan.md": "# orphan\n\n[self](orphan.md)\n"})
    assert unlinked_pages(root) == ["docs/benchmarks/orphan.md is linked from no other doc (README.md or docs/)"]


def test_a_subcommand_missing_from_the_table_or_a_split_table_is_found(tmp_path: Path) -> None:
    root = make_repo(tmp_path, {})
    assert missing_subcommands(root, ["up", "echo", "view"]) == [
        "`quadscout view` has no row in README.md's command table"]
    split = (tmp_path / "README.md").read_text().replace("| `quadscout echo KEY`", "\n| `quadscout echo KEY`")
    (tmp_path / "README.md").write_text(split)
    problems = missing_subcommands(root, ["up", "echo"])
    assert problems[0].startswith("README.md's command table is split into 2 tables"), problems
    assert "`quadscout echo` has no row in README.md's command table" in problems


def test_a_dependency_the_readme_does_not_name_is_found(tmp_path: Path) -> None:
    root = make_repo(tmp_path, {"pyproject.toml": '[project]\nname = "r"\n'
                                                   'dependencies = ["numpy>=1", "rerun-sdk>=0.41,<0.42"]\n'})
    assert unnamed_dependencies(root) == ["README.md does not name the runtime dependency 'rerun-sdk' "
                                          "(pyproject.toml)"]
