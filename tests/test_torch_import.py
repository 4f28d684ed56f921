"""The package's torch users take torch from barrierless.torch_import (triton before Mesa)."""

import ast
import pathlib

_ROOT = pathlib.Path(__file__).resolve().parents[1]
_FOLDERS = ("core", "systems", "diagrams", "verification", "learning", "apps", "models")


def _imports(tree: ast.AST) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_every_module_that_imports_torch_loads_it_through_torch_import():
    users, wrong = [], []
    for folder in _FOLDERS:
        for path in sorted((_ROOT / folder).rglob("*.py")):
            if path.name == "torch_import.py":
                continue
            names = _imports(ast.parse(path.read_text(), str(path)))
            through = "barrierless.torch_import" in names
            if through or any(n == "torch" or n.startswith("torch.") for n in names):
                users.append(path)
                if not through:
                    wrong.append(str(path.relative_to(_ROOT)))
    assert len(users) >= 5  # the detector, the dataset, the training and two commands
    assert not wrong, f"take torch from barrierless.torch_import in: {wrong}"
