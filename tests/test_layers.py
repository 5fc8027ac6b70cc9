"""Import layers of ``src/``: every import points down the layer order, no
modules import each other in a ring, and the structured-light core stays free
of the ML frameworks.

The checker reads the source with ``ast``, so it sees every import whether or
not a test runs it: module-level and function-local ``import``/``from``
statements, relative imports, ``importlib.import_module("src...")`` and
``{"_target_": "src..."}`` literals. Hydra ``_target_: src...`` strings under
``conf/`` must name a module and a top-level name that exist.
"""
from __future__ import annotations

import ast
import functools
import re
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "src"

# Lowest first: a module may import its own layer and the layers before it.
# ``entry`` is the top-level scripts (src/train.py, src/eval.py, ...), which
# import no other entry point: what two of them share lives in a layer below.
LAYERS = ("utils", "structured_light", "simulate", "calibration", "data", "models", "evaluation", "entry")
ENTRY = "entry"
# Frameworks the structured-light core must not pull in, directly or through
# the modules it imports: it stays importable with torch, numpy and PIL alone.
CORE = "structured_light"
CORE_FORBIDDEN = ("lightning", "pytorch_lightning", "torchmetrics", "kornia", "mlflow", "hydra", "omegaconf",
                  "torchvision")


@dataclass(frozen=True)
class Import:
    """One import of ``target`` (a module of the package, or an external top-level name) at ``path:line``."""

    importer: str
    target: str
    path: Path
    line: int

    def where(self, root: Path) -> str:
        return f"{self.path.relative_to(root)}:{self.line}"


def package_modules(package_dir: Path) -> dict[str, Path]:
    """``{dotted module name: file}`` of every ``.py`` under ``package_dir`` (packages by their ``__init__``)."""
    modules = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = path.relative_to(package_dir.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def extension_modules(package_dir: Path) -> set[str]:
    """Compiled modules (``_decode_kernel.c``, built or not): importable, with no imports of their own."""
    found = set()
    for pattern in ("*.c", "*.so", "*.pyd"):
        for path in package_dir.rglob(pattern):
            parent = path.parent.relative_to(package_dir.parent).parts
            found.add(".".join(parent + (path.name.split(".")[0],)))
    return found


def layer_of(module: str, modules: dict[str, Path]) -> str:
    """``src.data.toy`` -> ``data``; a top-level script ``src.train`` -> ``entry``; ``src`` itself -> the lowest."""
    parts = module.split(".")
    if len(parts) == 1:
        return LAYERS[0]
    if len(parts) == 2 and modules[module].name != "__init__.py":
        return ENTRY
    return parts[1]


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The longest prefix of ``name`` that is a module of the package."""
    parts = name.split(".")
    for end in range(len(parts), 0, -1):
        candidate = ".".join(parts[:end])
        if candidate in modules:
            return candidate
    return None


def _string_arg(node: ast.Call) -> str | None:
    if node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
        return node.args[0].value
    return None


def imports_of(module: str, path: Path, modules: dict[str, Path], package: str = PACKAGE,
               extensions: frozenset[str] = frozenset()) -> list[Import]:
    """Every import in ``path`` (any depth of the tree): package modules by full name, others by top-level
    name; compiled ``extensions`` of the package are leaves and left out."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_package = path.name == "__init__.py"
    here = module if is_package else module.rpartition(".")[0]
    found: list[Import] = []

    def add(name: str, line: int) -> None:
        if name in extensions:  # no imports of its own: it counts as its package, which holds its wrapper
            owner = name.rpartition(".")[0]
            if owner != here:
                add(owner, line)
            return
        top = name.split(".")[0]
        if top != package:
            found.append(Import(module, top, path, line))
            return
        target = _resolve(name, modules)
        if target is None:
            raise AssertionError(f"{path}:{line}: imports {name}, which is not a module of {package}/")
        if target != module:
            found.append(Import(module, target, path, line))

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = here.split(".")
                if node.level > 1:
                    base_parts = base_parts[: -(node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base.split(".")[0] != package:
                add(base, node.lineno)
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                add(sub if alias.name != "*" and (sub in modules or sub in extensions) else base, node.lineno)
        elif isinstance(node, ast.Call):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
            text = _string_arg(node)
            if called in ("import_module", "__import__", "get_class", "get_method", "get_object") and text:
                if text.split(".")[0] == package:
                    add(text, node.lineno)
        elif isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if (isinstance(key, ast.Constant) and key.value == "_target_" and isinstance(value, ast.Constant)
                        and isinstance(value.value, str) and value.value.split(".")[0] == package):
                    add(value.value, value.lineno)
    return list(dict.fromkeys(found))  # ``from x import a, b`` is one import


@functools.lru_cache(maxsize=None)  # one parse of src/ serves the three repository checks
def import_graph(package_dir: Path) -> tuple[dict[str, Path], list[Import]]:
    modules = package_modules(package_dir)
    extensions = frozenset(extension_modules(package_dir))
    edges = [imp for name, path in modules.items()
             for imp in imports_of(name, path, modules, package_dir.name, extensions)]
    return modules, edges


def layer_violations(package_dir: Path) -> list[str]:
    """Imports from a lower layer to a higher one, between two entry points, or from an unknown layer."""
    root = package_dir.parent
    modules, edges = import_graph(package_dir)
    problems = []
    for name in modules:
        if layer_of(name, modules) not in LAYERS:
            problems.append(f"{modules[name].relative_to(root)}: package {layer_of(name, modules)!r} is in no layer; "
                            f"add it to LAYERS in tests/test_layers.py ({' <- '.join(LAYERS)})")
    for imp in edges:
        if imp.target not in modules:
            continue
        low, high = layer_of(imp.importer, modules), layer_of(imp.target, modules)
        if low not in LAYERS or high not in LAYERS:
            continue
        if LAYERS.index(high) > LAYERS.index(low):
            problems.append(f"{imp.where(root)}: {imp.importer} (layer {low}) imports {imp.target} "
                            f"(layer {high}), a higher layer")
        elif low == high == ENTRY:
            problems.append(f"{imp.where(root)}: entry point {imp.importer} imports entry point {imp.target}; "
                            "move what they share into a layer below")
    return problems


def import_cycles(package_dir: Path) -> list[str]:
    """Rings of modules importing each other (strongly connected components of the import graph)."""
    root = package_dir.parent
    modules, edges = import_graph(package_dir)
    graph: dict[str, set[str]] = {name: set() for name in modules}
    for imp in edges:
        if imp.target in modules:
            graph[imp.importer].add(imp.target)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(node: str) -> None:  # Tarjan; the graph has ~150 nodes, recursion is fine
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for name in sorted(graph):
        if name not in index:
            visit(name)
    problems = []
    for component in components:
        inside = [imp for imp in edges if imp.importer in component and imp.target in component]
        detail = "; ".join(f"{imp.where(root)} {imp.importer} -> {imp.target}" for imp in inside)
        problems.append(f"import cycle between {', '.join(component)}: {detail}")
    return problems


def core_framework_imports(package_dir: Path, core: str = CORE, forbidden=CORE_FORBIDDEN) -> list[str]:
    """Forbidden frameworks that a ``core`` module imports, itself or through package modules it imports."""
    root = package_dir.parent
    modules, edges = import_graph(package_dir)
    by_importer: dict[str, list[Import]] = {}
    for imp in edges:
        by_importer.setdefault(imp.importer, []).append(imp)
    problems = []
    for start in sorted(m for m in modules if layer_of(m, modules) == core):
        chain = {start: [start]}
        todo = [start]
        while todo:
            current = todo.pop()
            for imp in by_importer.get(current, []):
                if imp.target in modules:
                    if imp.target not in chain:
                        chain[imp.target] = chain[current] + [imp.target]
                        todo.append(imp.target)
                elif imp.target in forbidden:
                    via = " -> ".join(chain[current])
                    problems.append(f"{imp.where(root)}: {imp.target} is imported by {via}; "
                                    f"{core} may use torch but no ML framework beyond it")
    return sorted(set(problems))


def hydra_target_problems(conf_dir: Path, package_dir: Path) -> list[str]:
    """``_target_: src...`` strings of ``conf/`` that name no existing module or no top-level name in it."""
    modules = package_modules(package_dir)
    pattern = re.compile(r"_target_\s*[:=]\s*[\"']?(" + re.escape(package_dir.name) + r"(?:\.\w+)+)")
    problems = []
    for path in sorted(conf_dir.rglob("*.yaml")):
        for line_no, line in enumerate(path.read_text().splitlines(), 1):
            for match in pattern.finditer(line):
                target = match.group(1)
                module = _resolve(target, modules)
                where = f"{path.relative_to(conf_dir.parent)}:{line_no}"
                if module is None or module == target:
                    problems.append(f"{where}: _target_ {target} names no class or function of a module in "
                                    f"{package_dir.name}/")
                    continue
                name = target[len(module) + 1:].split(".")[0]
                if name not in _top_level_names(modules[module]):
                    problems.append(f"{where}: _target_ {target}: {modules[module].relative_to(package_dir.parent)} "
                                    f"defines no {name!r}")
    return problems


def _top_level_names(path: Path) -> set[str]:
    names = set()
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names.update(t.id for t in targets if isinstance(t, ast.Name))
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names.update((a.asname or a.name).split(".")[0] for a in node.names)
    return names


# ------------------------------------------------------------------ the repository
def test_src_imports_only_downward():
    problems = layer_violations(ROOT / PACKAGE)
    assert not problems, f"layer order {' <- '.join(LAYERS)}:\n" + "\n".join(problems)


def test_src_has_no_import_cycles():
    problems = import_cycles(ROOT / PACKAGE)
    assert not problems, "\n".join(problems)


def test_structured_light_imports_no_ml_framework():
    problems = core_framework_imports(ROOT / PACKAGE)
    assert not problems, "\n".join(problems)


def test_hydra_targets_exist():
    problems = hydra_target_problems(ROOT / "conf", ROOT / PACKAGE)
    assert not problems, "\n".join(problems)


# ------------------------------------------------------------------ the checker itself
def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return tmp_path / PACKAGE


CLEAN = {
    "src/__init__.py": "",
    "src/utils/__init__.py": "",
    "src/utils/atomic.py": "import os\n",
    "src/structured_light/__init__.py": "from .decode import *\n",
    "src/structured_light/decode.py": "import torch\nfrom src.utils.atomic import os\n",
    "src/data/__init__.py": "",
    "src/data/toy.py": "from src.structured_light import decode\n",
    "src/models/__init__.py": "",
    "src/models/net.py": "from ..data import toy\nfrom . import losses\n",
    "src/models/losses.py": "import torch\n",
    "src/train.py": "def main():\n    from src.models.net import x\n",
    "src/eval.py": "import src.data.toy\n",
}


def test_checker_passes_a_clean_tree(tmp_path):
    package = _tree(tmp_path, CLEAN)
    assert layer_violations(package) == []
    assert import_cycles(package) == []
    assert core_framework_imports(package) == []


def test_checker_names_file_line_and_layers_of_an_upward_import(tmp_path):
    """A function-local import from data up to models (as ``src/data/toy.py`` had)."""
    package = _tree(tmp_path, {**CLEAN, "src/data/toy.py": """\
        import torch


        def scene():
            from src.models.net import toy_batch
            return toy_batch()
        """})
    (problem,) = layer_violations(package)
    assert problem.startswith("src/data/toy.py:5: src.data.toy (layer data) imports src.models.net (layer models)")


@pytest.mark.parametrize("statement", [
    "from ..models import net",                                   # relative, resolves to the submodule
    "from ..models.net import x",
    "import src.models.net as net",
    "import importlib\nM = importlib.import_module('src.models.net')",
    "CONFIG = {'_target_': 'src.models.net.Net'}",
])
def test_checker_sees_every_import_form(tmp_path, statement):
    package = _tree(tmp_path, {**CLEAN, "src/utils/atomic.py": statement + "\n"})
    problems = layer_violations(package)
    assert len(problems) == 1 and "(layer utils) imports src.models.net (layer models)" in problems[0], problems


def test_checker_counts_a_compiled_kernel_as_its_package(tmp_path):
    """``from . import _kernel`` inside its package is no cycle; the kernel imported from a lower layer is upward."""
    package = _tree(tmp_path, {**CLEAN, "src/models/_kernel.c": "",
                               "src/models/losses.py": "try:\n    from . import _kernel\nexcept ImportError:\n"
                                                       "    _kernel = None\n"})
    assert layer_violations(package) == [] and import_cycles(package) == []
    (tmp_path / "src/utils/atomic.py").write_text("import importlib\nK = importlib.import_module('src.models._kernel')\n")
    import_graph.cache_clear()
    (problem,) = layer_violations(package)
    assert "src.utils.atomic (layer utils) imports src.models (layer models)" in problem


def test_checker_finds_entry_points_importing_each_other(tmp_path):
    """``src/train.py`` and ``src/eval.py`` importing each other inside functions."""
    package = _tree(tmp_path, {**CLEAN,
                               "src/train.py": "def main():\n    from src.eval import evaluate_pipeline\n",
                               "src/eval.py": "def run():\n    from src.train import build_loggers\n"})
    problems = layer_violations(package)
    assert sorted(p.split(":")[0] for p in problems) == ["src/eval.py", "src/train.py"], problems
    (cycle,) = import_cycles(package)
    assert "src.eval, src.train" in cycle and "src/train.py:2" in cycle and "src/eval.py:2" in cycle


def test_checker_finds_a_cycle_inside_one_layer(tmp_path):
    package = _tree(tmp_path, {**CLEAN, "src/models/losses.py": "from src.models.net import x\n"})
    assert layer_violations(package) == []
    (cycle,) = import_cycles(package)
    assert cycle.startswith("import cycle between src.models.losses, src.models.net")


def test_checker_finds_a_domain_module_in_utils(tmp_path):
    """Whole-pipeline evaluation in utils importing data and models (as ``src/utils/evaluation.py`` did)."""
    package = _tree(tmp_path, {**CLEAN, "src/utils/evaluation.py": "from src.data.toy import x\n"
                                                                    "from src.models.net import y\n"})
    problems = layer_violations(package)
    assert [p.split(": ")[0] for p in problems] == ["src/utils/evaluation.py:1", "src/utils/evaluation.py:2"]


def test_checker_refuses_a_package_in_no_layer(tmp_path):
    package = _tree(tmp_path, {**CLEAN, "src/extras/__init__.py": "", "src/extras/tool.py": ""})
    problems = layer_violations(package)
    assert problems and all("'extras' is in no layer" in p for p in problems)


def test_checker_finds_a_framework_reached_through_utils(tmp_path):
    package = _tree(tmp_path, {**CLEAN, "src/utils/atomic.py": "def log():\n    import mlflow\n"})
    problems = core_framework_imports(package)
    assert problems and all(p.startswith("src/utils/atomic.py:2: mlflow is imported by src.structured_light") for p in problems)
    assert any("by src.structured_light.decode -> src.utils.atomic;" in p for p in problems), problems


def test_checker_finds_a_stale_hydra_target(tmp_path):
    package = _tree(tmp_path, {**CLEAN, "src/data/toy.py": "class ToyScenes:\n    pass\n",
                               "conf/data/toy.yaml": "scenes:\n  _target_: src.data.toy.ToyScenes\n",
                               "conf/data/old.yaml": "scenes:\n  _target_: src.models.toy.ToyScenes\n"
                                                     "net:\n  _target_: src.data.toy.Missing\n"})
    problems = hydra_target_problems(tmp_path / "conf", package)
    assert [p.split(": ")[0] for p in problems] == ["conf/data/old.yaml:2", "conf/data/old.yaml:4"], problems
