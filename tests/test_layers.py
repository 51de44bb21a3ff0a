"""The layers of docs/architecture.md: an import only ever points down, and the numpy layers
never import torch. One exception: the command line's ``train`` and ``paper`` run the
recipes, which they import inside the command, never at module level."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "torchrl_atc"
RANK = {"keys": 0, "geodesy": 0, "maps": 0, "progress": 0, "data": 1, "sim": 2, "bridge": 3, "envs": 4, "modules": 5, "objectives": 6,
        "record": 7, "training": 8, "evaluation": 9, "console": 9, "cli": 10, "__main__": 11, "recipes": 12}
"""Lower imports nothing higher; the same rank imports nothing of the other."""
NUMPY_ONLY = {"keys", "geodesy", "maps", "progress", "data", "sim"}
LAZY_UP = {("cli", "recipes")}
"""(layer, higher layer) pairs allowed inside a function only."""


def _imports(path: Path):
    """(module, whether the import is inside a function) of every import in ``path``."""
    tree = ast.parse(path.read_text())
    lazy = {id(node) for fn in ast.walk(tree) if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef))
            for node in ast.walk(fn)}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module, id(node) in lazy
        elif isinstance(node, ast.Import):
            yield from ((alias.name, id(node) in lazy) for alias in node.names)


def test_every_import_points_down_the_layers():
    wrong = []
    for path in PACKAGE.rglob("*.py"):
        layer = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        if layer == "__init__":
            continue
        assert layer in RANK, f"{path}: a module outside the known layers; add it to docs/architecture.md and here"
        for module, lazy in _imports(path):
            top, _, rest = module.partition(".")
            if top == "torchrl_atc" and rest:
                target = rest.split(".")[0]
                if target != layer and RANK[target] >= RANK[layer] and not (lazy and (layer, target) in LAZY_UP):
                    wrong.append(f"{path.relative_to(PACKAGE)} imports {module}")
            if layer in NUMPY_ONLY and top in ("torch", "tensordict", "torchrl"):
                wrong.append(f"{path.relative_to(PACKAGE)} imports {module} (numpy only)")
    assert not wrong, "\n".join(wrong)


def test_no_two_packages_import_each_other_even_inside_functions():
    # the one import up the layers (cli's train and paper run the recipes) must not be answered
    # by one down: what both need (options, errors) lives below both, in console
    edges = set()
    for path in PACKAGE.rglob("*.py"):
        layer = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        for module, _ in _imports(path):
            top, _, rest = module.partition(".")
            if top == "torchrl_atc" and rest and rest.split(".")[0] != layer:
                edges.add((layer, rest.split(".")[0]))
    assert ("cli", "recipes") in edges  # the one lazy import up is there, so the check below can fail
    cycles = sorted((a, b) for a, b in edges if (b, a) in edges and a < b)
    assert not cycles, f"packages importing each other: {cycles}"
