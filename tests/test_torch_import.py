"""triton (where installed) before Mesa's LLVM: the package's torch users take torch from
barrierless.torch_import, and every VTK renderer it makes is preceded by load_triton_first."""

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
            if path.name in ("torch_import.py", "triton_first.py"):
                continue
            names = _imports(ast.parse(path.read_text(), str(path)))
            through = "barrierless.torch_import" in names
            if through or any(n == "torch" or n.startswith("torch.") for n in names):
                users.append(path)
                if not through:
                    wrong.append(str(path.relative_to(_ROOT)))
    assert len(users) >= 5  # the detector, the dataset, the training and two commands
    assert not wrong, f"take torch from barrierless.torch_import in: {wrong}"


def _calls(tree: ast.AST) -> set[str]:
    return {
        node.func.id if isinstance(node.func, ast.Name) else node.func.attr
        for node in ast.walk(tree)
        if isinstance(node, ast.Call) and isinstance(node.func, (ast.Name, ast.Attribute))
    }


def test_every_module_that_makes_a_vtk_renderer_loads_triton_first():
    makers, wrong = [], []
    for folder in _FOLDERS:
        for path in sorted((_ROOT / folder).rglob("*.py")):
            calls = _calls(ast.parse(path.read_text(), str(path)))
            if "MakeRenderEngineVtk" in calls:
                makers.append(path)
                if "load_triton_first" not in calls:
                    wrong.append(str(path.relative_to(_ROOT)))
    assert len(makers) >= 2  # the cell's cameras and the held-out family's frames
    assert not wrong, f"call load_triton_first() before MakeRenderEngineVtk in: {wrong}"
