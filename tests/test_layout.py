"""The package layout: rooms import only rooms below them, through the room's public names.

The order is the numbered list in ``hanes_agents/__init__.py``'s docstring; these tests
read it from there, so the documented order is the enforced one.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import hanes_agents

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "hanes_agents"


def _order() -> list[str]:
    doc = hanes_agents.__doc__ or ""
    return re.findall(r"^\d+\.\s+``(\w+)``", doc, flags=re.M)


ORDER = _order()
RANK = {room: i for i, room in enumerate(ORDER)}


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "(package)"


def _module_of(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str, list[str]]]:
    """(line, absolute module, names) of every import in the file, function-level ones included."""
    tree = ast.parse(path.read_text(), filename=str(path))
    me = _module_of(path)
    pkg = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name, []) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod, [a.name for a in node.names]))
    return out


def _sources(top: Path) -> list[Path]:
    return sorted(p for p in top.rglob("*.py") if "__pycache__" not in p.parts)


def test_documented_order_names_every_room():
    rooms = {p.name for p in PKG.iterdir() if (p / "__init__.py").exists()}
    modules = {p.stem for p in PKG.glob("*.py") if p.stem != "__init__"}
    assert ORDER, "hanes_agents/__init__.py lists no rooms"
    assert set(ORDER) == rooms | modules, "every folder and top-level module of hanes_agents is a numbered room"


def test_every_room_says_what_it_may_import():
    for room in ORDER:
        init = PKG / room / "__init__.py"
        if init.exists():
            doc = ast.get_docstring(ast.parse(init.read_text())) or ""
            assert "May import" in doc, f"{init}: the docstring should say what the room may import"


def test_no_import_runs_up_the_layers():
    wrong = []
    for path in _sources(PKG):
        me = _room(_module_of(path))
        for line, mod, _names in _imports(path):
            if mod.startswith("hanes_agents.") and me in RANK and RANK[_room(mod)] > RANK[me]:
                wrong.append(f"{path.relative_to(ROOT)}:{line} ({me}) imports {mod}")
    assert not wrong, "\n".join(wrong)


def test_rooms_are_entered_through_their_public_names():
    """Across rooms, ``from hanes_agents.nash import solve``, not ``from hanes_agents.nash.solvers import solve``."""
    wrong = []
    for path in _sources(PKG):
        me = _room(_module_of(path))
        for line, mod, _names in _imports(path):
            parts = mod.split(".")
            if parts[0] == "hanes_agents" and len(parts) > 2 and parts[1] != me:
                wrong.append(f"{path.relative_to(ROOT)}:{line} imports {mod}")
    assert not wrong, "\n".join(wrong)


def test_transport_knows_nothing_of_control():
    wrong = [
        f"{path.relative_to(ROOT)}:{line} imports {mod}"
        for path in _sources(ROOT / "hanes_bus")
        for line, mod, _names in _imports(path)
        if mod.split(".")[0] == "hanes_agents"
    ]
    assert not wrong, "\n".join(wrong)
