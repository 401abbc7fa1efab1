"""The project's layering, read from its source: which wing each module belongs to, the imports between
modules (the abstract syntax tree's, those inside functions and under ``TYPE_CHECKING`` too) and the ones that
go the wrong way. ``tests/test_components.py`` holds the tree to it; ``scripts/architecture_figure.py`` draws
it (docs/ARCHITECTURE.md)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("ans_debit", "mapping", "planning", "perception", "viz")


def imports_of(path: Path, module: str, type_checking: bool = False) -> set[str]:
    """Project modules imported by a file (module level and inside functions; under TYPE_CHECKING too only
    with ``type_checking``)."""
    tree = ast.parse(path.read_text())
    out = set()
    pkg = module.rsplit(".", 1)[0] if not path.name == "__init__.py" else module

    def visit(node):
        if not type_checking and isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            return
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = pkg.split(".")
                parts = parts[: len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return out


def modules_of(root: Path) -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in (root / pkg).rglob("*.py"):
            rel = f.relative_to(root).with_suffix("")
            name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
            mods[name] = f
    return mods


WINGS = {
    "perception": 0,
    "planning": 0,
    "mapping": 1,
    "ans_debit.base": 2,
    "ans_debit.sim": 3,
    "ans_debit.agent": 4,
    "viz": 4,
    "ans_debit.runs": 5,
    "ans_debit.training": 5,
    "ans_debit.tools": 6,
    "ans_debit.cli": 7,
}
"""The layers of docs/ARCHITECTURE.md: a wing imports only wings of a lower rank (and itself); the package root
``ans_debit`` (its ``__init__``) imports nothing of the project."""


def wing_of(module: str) -> str | None:
    best = None
    for w in WINGS:
        if (module == w or module.startswith(w + ".")) and (best is None or len(w) > len(best)):
            best = w
    return best


def wrong_way_imports(root: Path) -> list[str]:
    """Every import (TYPE_CHECKING ones included) of a project module by one of a wing at the same or a
    higher rank than its own, other than its own wing's; and the one module pair kept apart inside a wing
    (``sim.navgrid`` knows no ``sim.scene``, which builds its grid from it)."""
    mods = modules_of(root)
    out = []
    for m, f in sorted(mods.items()):
        wm = wing_of(m)
        for i in sorted(imports_of(f, m, type_checking=True)):
            if i not in mods or i == m:
                continue
            wi = wing_of(i)
            if wm is None:
                if m == "ans_debit":
                    out.append(f"{m} imports {i}")
                continue
            if wi is None or wi == wm:
                continue
            if WINGS[wi] >= WINGS[wm]:
                out.append(f"{m} ({wm}, rank {WINGS[wm]}) imports {i} ({wi}, rank {WINGS[wi]})")
    nav = mods.get("ans_debit.sim.navgrid")
    if nav is not None and "ans_debit.sim.scene" in imports_of(nav, "ans_debit.sim.navgrid", type_checking=True):
        out.append("ans_debit.sim.navgrid imports ans_debit.sim.scene")
    return out
