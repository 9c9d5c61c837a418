"""The package's layering (README 'Layout'): a module imports only from its own layer or lower ones.

Every import statement of every module under piezorun/ is parsed (ast: module level, inside
functions and under TYPE_CHECKING alike) and its target's layer compared with the importer's."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "piezorun"

# lowest first, as README's Layout lists them; a module or package of piezorun/ not named here fails
LAYERS = [
    {"signals", "layout", "lti", "jit", "closed_forms"},
    {"effects"},   # config's effect sections are the effects' parameter models
    {"config"},
    {"plant"},
    {"daq"},
    {"control"},
    {"io"},
    {"analysis"},
    {"experiments"},
    {"cli"},
]
LEVEL = {name: i for i, names in enumerate(LAYERS) for name in names}


def _module(path: Path) -> tuple[str, str]:
    """(dotted module name, the package its relative imports start from)."""
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    if parts[-1] == "__init__":
        name = ".".join(parts[:-1])
        return name, name
    name = ".".join(parts)
    return name, name.rsplit(".", 1)[0]


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute target) of every import in the file; ``from X import y`` gives X.y."""
    _, pkg = _module(path)
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out += [(node.lineno, f"{mod}.{a.name}") for a in node.names]
    return out


def layer(dotted: str) -> str | None:
    """The layer name of a piezorun module (its first component under piezorun), None outside."""
    parts = dotted.split(".")
    return parts[1] if parts[0] == "piezorun" and len(parts) > 1 else None


def upward_imports() -> list[str]:
    bad = []
    for path in sorted(PKG.rglob("*.py")):
        me = layer(_module(path)[0])
        if me is None:   # piezorun/__init__.py: the package's facade (lazy accessors), above every layer
            continue
        for line, target in imports(path):
            to = layer(target)
            if to is not None and to in LEVEL and LEVEL[to] > LEVEL[me]:
                bad.append(f"{path.relative_to(PKG.parent)}:{line}: {me} imports {target} (a higher layer)")
    return bad


def test_every_module_has_a_layer():
    names = {p.stem if p.is_file() else p.name for p in PKG.iterdir()
             if (p.suffix == ".py" and p.stem != "__init__") or (p.is_dir() and (p / "__init__.py").exists())}
    assert names - set(LEVEL) == set(), "place the new module in LAYERS and README's Layout"


def test_no_module_imports_a_higher_layer():
    assert upward_imports() == []


@pytest.mark.parametrize("source, importer, bad", [
    ("from .plant.parameters import StageParams\n", "config.py", True),
    ("def f():\n    from .plant import hysteresis\n", "config.py", True),
    ("from ..config import Config\n", "plant/parameters.py", False),
    ("import piezorun.cli.main\n", "daq/chain.py", True),
    ("from . import rls\n", "control/board.py", False),
])
def test_the_check_sees_an_upward_import(tmp_path, monkeypatch, source, importer, bad):
    """The parser on a planted import (a relative one, one inside a function, an absolute one)."""
    import sys

    root = tmp_path / "piezorun"
    f = root / importer
    f.parent.mkdir(parents=True, exist_ok=True)
    f.write_text(source)
    monkeypatch.setattr(sys.modules[__name__], "PKG", root)
    assert bool(upward_imports()) is bad
