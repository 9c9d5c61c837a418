"""The static gain b0bar K_q / a0bar of (6) + (15) and its vanishing-loop form b0bar (c - b) / a0bar
are written once (piezorun/closed_forms.py); every other module calls those functions.

The library's expressions are parsed (ast: docstrings and comments are not code) and each product
/ quotient chain is read by its operands' names."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from piezorun import closed_forms
from piezorun.control.feedforward import static_gain as board_static_gain

PKG = Path(__file__).resolve().parents[1] / "piezorun"
HOME = PKG / "closed_forms.py"
B0 = re.compile(r"^b0(bar)?(_h|_hat|_i)?$")
KQ = re.compile(r"^k_?q(_h|_hat|_i)?$", re.I)


def _leaf(node: ast.AST) -> str:
    """The name an operand reads by: x, p.x, d["x"], b[E.x] -> x."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.Subscript):
        key = _leaf(node.slice)
        return key if key else _leaf(node.value)
    if isinstance(node, ast.Call) and node.args and isinstance(node.func, ast.Name) and node.func.id == "float":
        return _leaf(node.args[0])
    return ""


def _chain(node: ast.AST, num: list, den: list, flip: bool = False) -> None:
    """Operands of a product / quotient chain into numerator and denominator."""
    if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Mult, ast.Div)):
        _chain(node.left, num, den, flip)
        _chain(node.right, num, den, flip ^ isinstance(node.op, ast.Div))
    else:
        (den if flip else num).append(node)


def formulas(source: str) -> list[tuple[int, str]]:
    """(line, expression) of each static-gain formula written out in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.BinOp):
            continue
        if isinstance(node.op, ast.Sub) and {_leaf(node.left), _leaf(node.right)} == {"gain_c", "gain_b"}:
            found.append((node.lineno, ast.unparse(node)))   # b0bar c / a0bar - b0bar b / a0bar
            continue
        if not isinstance(node.op, (ast.Mult, ast.Div)):
            continue
        num, den = [], []
        _chain(node, num, den)
        n, d = [_leaf(x) for x in num], [_leaf(x) for x in den]
        loop = any(isinstance(x, ast.BinOp) and isinstance(x.op, ast.Sub)
                   and (_leaf(x.left), _leaf(x.right)) in (("c", "b"), ("c_h", "b_h")) for x in num)
        gain = any(KQ.match(x) for x in n) or loop
        divided = "a0bar" in d or "inv_a0bar" in n
        if any(B0.match(x) for x in n) and gain and divided:
            found.append((node.lineno, ast.unparse(node)))
    return found


def test_the_static_gain_is_written_once():
    """No module but closed_forms.py writes b0bar K_q / a0bar or b0bar (c - b) / a0bar out."""
    hits = [f"{p.relative_to(PKG.parent)}:{line}: {expr}" for p in sorted(PKG.rglob("*.py")) if p != HOME
            for line, expr in formulas(p.read_text(encoding="utf-8"))]
    # the outermost chain and its sub-chains may both match: one line each is enough to name
    assert sorted(set(hits)) == []


def test_the_one_definition_is_found():
    """The detector sees the definitions themselves (so the test above can fail)."""
    exprs = [e for _, e in formulas(HOME.read_text(encoding="utf-8"))]
    assert "b0bar * kq / a0bar" in exprs and "gain_c - gain_b" in exprs


@pytest.mark.parametrize("code", [
    "g = b0_h * kq_h * K.inv_a0bar",
    "g = est['b0bar'] * est['kq'] / p.a0bar",
    "g = self.b0bar * (self.c - self.b) / self.a0bar",
    "g = float(st['gain_c']) - float(st['gain_b'])",
    "g = est[E.kq] * est[E.b0bar] / cp[CP.a0bar]",
])
def test_a_written_out_formula_is_found(code):
    assert formulas(code)


@pytest.mark.parametrize("code", [
    "beta = b0_h * kq_h * K.inv_a0p",          # beta of the reduced model (24): over a0bar', not a0bar
    "x = b0_h * K.inv_a0bar * red[RED.d_lp]",  # b0bar/a0bar times a charge
])
def test_other_products_are_not_the_static_gain(code):
    assert not formulas(code)


def test_the_board_compiles_the_same_function():
    """control/feedforward.static_gain is closed_forms.static_gain compiled: the same value to the bit."""
    assert board_static_gain.py_func is closed_forms.static_gain
    assert board_static_gain(1.3e13, 2.1e-6, 1.2e8) == closed_forms.static_gain(1.3e13, 2.1e-6, 1.2e8)
