"""The layers of docs/architecture.md: an import only ever points down, and the numpy layers
never import torch."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "torchrl_atc"
RANK = {"keys": 0, "geodesy": 0, "maps": 0, "data": 1, "sim": 2, "bridge": 3, "envs": 4, "modules": 5, "objectives": 6,
        "record": 7, "training": 8, "evaluation": 9, "cli": 10, "__main__": 11}
"""Lower imports nothing higher; the same rank imports nothing of the other."""
NUMPY_ONLY = {"keys", "geodesy", "maps", "data", "sim"}


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            yield node.module
        elif isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)


def test_every_import_points_down_the_layers():
    wrong = []
    for path in PACKAGE.rglob("*.py"):
        layer = path.relative_to(PACKAGE).parts[0].removesuffix(".py")
        if layer == "__init__":
            continue
        assert layer in RANK, f"{path}: a module outside the known layers; add it to docs/architecture.md and here"
        for module in _imports(path):
            top, _, rest = module.partition(".")
            if top == "torchrl_atc" and rest:
                target = rest.split(".")[0]
                if target != layer and RANK[target] >= RANK[layer]:
                    wrong.append(f"{path.relative_to(PACKAGE)} imports {module}")
            if layer in NUMPY_ONLY and top in ("torch", "tensordict", "torchrl"):
                wrong.append(f"{path.relative_to(PACKAGE)} imports {module} (numpy only)")
    assert not wrong, "\n".join(wrong)
