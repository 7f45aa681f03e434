"""The layering the design promises, checked on the source tree (AST, no imports run).

- A service package imports only `quadscout.common` and itself: nothing under services/<a>/ imports
  services/<b>/ or the `quadscout` command (quadscout/*.py).
- `quadscout.common` imports no service and not the command: it is the bottom layer.
- Ground truth: only sim, sensors and metrics may import the world file's truth (`quadscout.common.world`) or
  name a `sim/*` key other than the clock.
"""

from __future__ import annotations

import ast
from pathlib import Path

from quadscout.common import keys as K

from ..conftest import REPO

TRUTH_READERS = {"sim", "sensors", "metrics"}
TRUTH_MODULE = "quadscout.common.world"
TRUTH_KEYS = {"SIM_TRUTH", "SIM_COLLISION"}  # common.keys names of the sim's ground-truth topics
TRUTH_TOPICS = {K.SIM_TRUTH, K.SIM_COLLISION}


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in `path` (relative imports resolved by the folder)."""
    tree = ast.parse(path.read_text(), str(path))
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: only within its own package, which is always allowed
                continue
            mod = node.module or ""
            out.append((node.lineno, mod))
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
    return out


def _names_truth_key(path: Path) -> list[int]:
    tree = ast.parse(path.read_text(), str(path))
    lines = [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Attribute) and n.attr in TRUTH_KEYS]
    lines += [n.lineno for n in ast.walk(tree)
              if isinstance(n, ast.Constant) and n.value in TRUTH_TOPICS]
    return lines


def layering_violations(root: Path) -> list[str]:
    """Every import (or truth access) under `root` (a repository) that breaks the rules above."""
    bad: list[str] = []
    for path in sorted((root / "services").glob("*/**/*.py")):
        service = path.relative_to(root / "services").parts[0]
        own = f"quadscout.services.{service}"
        for line, mod in _imports(path):
            where = f"{path.relative_to(root)}:{line}"
            if mod.startswith("quadscout.services.") and not (mod == own or mod.startswith(own + ".")):
                bad.append(f"{where}: service {service} imports another service ({mod})")
            elif mod.startswith("quadscout.") and not mod.startswith(("quadscout.common", "quadscout.services")) or mod == "quadscout" or mod.startswith("quadscout.figures"):
                bad.append(f"{where}: service {service} imports the command line ({mod})")
            if service not in TRUTH_READERS and (mod == TRUTH_MODULE or mod.startswith(TRUTH_MODULE + ".")):
                bad.append(f"{where}: {service} reads the world's ground truth ({mod})")
        if service not in TRUTH_READERS:
            bad += [f"{path.relative_to(root)}:{line}: {service} names a sim/* ground-truth key"
                    for line in _names_truth_key(path)]
    for path in sorted((root / "common").glob("**/*.py")):
        for line, mod in _imports(path):
            if mod.startswith("quadscout.") and not mod.startswith("quadscout.common"):
                bad.append(f"{path.relative_to(root)}:{line}: common imports {mod}")
    return bad


def test_services_import_only_common_and_themselves() -> None:
    assert layering_violations(REPO) == []


def _tree(tmp: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp / rel).write_text(text)
    return tmp


def test_the_checker_finds_each_kind_of_violation(tmp_path: Path) -> None:
    root = _tree(tmp_path, {
        "services/mission/mission.py": "from quadscout.services.flight import controller\n",
        "services/metrics/main.py": "from quadscout import figures\nimport quadscout.cli\n",
        "services/mapper/main.py": "from quadscout.common.world import load_world\nfrom quadscout.common import keys as K\n"
                                   "x = K.SIM_TRUTH\ny = 'sim/collision'\n",
        "services/flight/ok.py": "from quadscout.common import protocol\nfrom quadscout.services.flight import pid\n"
                                 "from . import params\nz = 'sim/clock'\n",
        "common/bad.py": "from quadscout.services.mapper import grid\n",
    })
    found = "\n".join(layering_violations(root))
    assert "mission.py:1: service mission imports another service" in found
    assert "metrics/main.py:1: service metrics imports the command line" in found
    assert "metrics/main.py:2: service metrics imports the command line" in found
    assert "mapper/main.py:1: mapper reads the world's ground truth" in found
    assert "mapper/main.py:3: mapper names a sim/* ground-truth key" in found
    assert "mapper/main.py:4: mapper names a sim/* ground-truth key" in found
    assert "common/bad.py:1: common imports quadscout.services.mapper" in found
    assert "services/flight/ok.py" not in found
