"""The algorithm registry: a lookup names what is known, every entry's runtime pieces
exist, and no module outside `algos/` chooses by an algorithm's name."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from dexdash.errors import UnknownNameError
from dexdash.policy.algos import ALGOS, SUPPORTED_ALGOS, algo, default_config

POLICY = Path(__file__).resolve().parents[2] / "dexdash" / "policy"


def test_an_unknown_algorithm_is_refused_with_the_known_ones():
    with pytest.raises(
        UnknownNameError, match=r"unknown algorithm 'iql'; valid: bc, diffusion_policy"
    ):
        algo("iql")
    assert SUPPORTED_ALGOS == tuple(ALGOS) == ("bc", "diffusion_policy")


@pytest.mark.parametrize("name", sorted(ALGOS))
def test_every_algorithm_names_its_policy_class_and_trainer(name):
    spec = algo(name)
    for path in (spec.policy, spec.trainer):
        module, _, attribute = path.partition(":")
        assert callable(getattr(importlib.import_module(module), attribute)), path
    assert default_config(name)["algo_name"] == name
    assert spec.name == name


def _names_an_algorithm(node: ast.AST) -> bool:
    """`x == "bc"`, `x != "diffusion_policy"`, `x in ("bc", ...)`: a branch on a name."""
    if not isinstance(node, ast.Compare):
        return False
    for side in (node.left, *node.comparators):
        values = side.elts if isinstance(side, ast.Tuple | ast.List | ast.Set) else [side]
        for value in values:
            if isinstance(value, ast.Constant) and value.value in ALGOS:
                return True
    return False


def test_only_the_algorithm_folders_choose_by_an_algorithm_name():
    found = [
        f"{path.relative_to(POLICY)}:{node.lineno}"
        for path in sorted(POLICY.rglob("*.py"))
        if "algos" not in path.relative_to(POLICY).parts
        for node in ast.walk(ast.parse(path.read_text()))
        if _names_an_algorithm(node)
    ]
    assert found == []
