"""The import rule of CONTRIBUTING.md, checked on the source: every module's imports (module level
and lazy ones inside functions alike), parsed with ``ast``, must point down the layers, and the
training stack (torch, stable-baselines3, TensorBoard) is imported only lazily outside training code."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Layer of a module, by its dotted name's longest matching prefix (higher imports lower).
LAYERS = {
    "mrb_gym": 0,  # core: plant, envs, scenarios, metrics, bounds, the roll-out, the policy registry
    "baselines": 1, "agents": 1,  # controllers
    "hw_adapter": 2,  # the rig adapter
    "mrb_gym.identify": 3,  # identification (reads the rig's log format)
    # command lines
    "train": 4, "evaluate": 4, "sweep": 4, "hw_adapter.__main__": 4, "mrb_gym.identify.__main__": 4,
    "mrb_gym.identify.cli": 4, "scripts": 4, "benchmarks": 4,
}
NAMES = {0: "core (mrb_gym)", 1: "controllers (baselines, agents)", 2: "rig (hw_adapter)",
         3: "identification (mrb_gym.identify)", 4: "command line"}
#: The training stack: never imported at module level outside these modules, so the core install
#: (no torch) can import everything else.
TRAINING = ("torch", "stable_baselines3", "sb3_contrib", "tensorboard", "rl_zoo3")
TRAINING_MODULES = ("train", "agents.mixed")  # training code: imported only by train.py


def layer_of(module: str) -> int | None:
    best = None
    for prefix, layer in LAYERS.items():
        if module == prefix or module.startswith(prefix + "."):
            if best is None or len(prefix) > len(best[0]):
                best = (prefix, layer)
    return None if best is None else best[1]


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def sources() -> list[Path]:
    files = [ROOT / "train.py", ROOT / "evaluate.py", ROOT / "sweep.py"]
    for pkg in ("mrb_gym", "baselines", "agents", "hw_adapter", "scripts", "benchmarks"):
        files += sorted((ROOT / pkg).rglob("*.py"))
    return [f for f in files if f.exists()]


def _type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def imports(path: Path) -> list[tuple[int, str, bool]]:
    """(line, absolute module imported, at module level and executed) for every import in ``path``."""
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: list[tuple[int, str, bool]] = []

    def visit(node: ast.AST, top: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                out.extend((child.lineno, a.name, top) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[:len(base) - (child.level - 1)]
                    mod = ".".join(base + ([child.module] if child.module else []))
                else:
                    mod = child.module or ""
                # ``from pkg import sub`` may import a submodule: check both names
                out.append((child.lineno, mod, top))
                out.extend((child.lineno, f"{mod}.{a.name}", top) for a in child.names)
            elif isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                visit(child, False)
            elif isinstance(child, ast.If) and _type_checking(child):
                visit(child, False)
            else:
                visit(child, top)

    visit(ast.parse(path.read_text(), str(path)), True)
    return out


def test_the_layer_table_covers_every_module():
    missing = [module_name(f) for f in sources() if layer_of(module_name(f)) is None]
    assert not missing, f"modules without a layer in LAYERS (add them, and to CONTRIBUTING.md): {missing}"


def test_no_module_imports_a_layer_above_its_own():
    bad = []
    own = {module_name(f) for f in sources()}
    for f in sources():
        me = module_name(f)
        mine = layer_of(me)
        for line, mod, _ in imports(f):
            if mod not in own and layer_of(mod) is None:
                continue  # the standard library or a third-party package
            theirs = layer_of(mod)
            if theirs is not None and theirs > mine:
                bad.append(f"{f.relative_to(ROOT)}:{line}: {me} ({NAMES[mine]}) imports {mod} ({NAMES[theirs]})")
    assert not bad, "upward imports (see CONTRIBUTING.md):\n" + "\n".join(bad)


def _own_module(mod: str, own: set[str]) -> str | None:
    """The project module an import names (``pkg.mod.attr`` -> ``pkg.mod``), or None."""
    while mod and mod not in own:
        mod = mod.rpartition(".")[0]
    return mod or None


def import_circles(files: list[Path]) -> list[list[str]]:
    """Groups of two or more modules that import one another, lazily or not (Tarjan's strongly
    connected components of the import graph; a package's ``__init__`` counts as the package)."""
    own = {module_name(f) for f in files}
    graph = {module_name(f): {m for _, mod, _ in imports(f) if (m := _own_module(mod, own)) and m != module_name(f)}
             for f in files}
    index, low, stack, on, out = {}, {}, [], set(), []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def _is_package_init(mod: str, members: list[str]) -> bool:
    return all(m == mod or m.startswith(mod + ".") for m in members)


def test_no_two_modules_import_each_other():
    """Imports run one way inside a layer too: no circle of modules (a package's ``__init__`` that
    re-exports its own modules is no circle)."""
    circles = [c for c in import_circles(sources()) if not any(_is_package_init(m, c) for m in c)]
    assert not circles, "modules importing one another: " + "; ".join(" <-> ".join(c) for c in circles)


def test_the_circle_check_can_fail(monkeypatch):
    a, b = ROOT / "hw_adapter" / "_probe_a.py", ROOT / "hw_adapter" / "_probe_b.py"
    text = {a: "from ._probe_b import x\n", b: "def f():\n    from ._probe_a import y\n"}
    monkeypatch.setattr(f"{__name__}.sources", lambda: [a, b])
    monkeypatch.setattr(Path, "read_text", lambda self, *k, **kw: text.get(self, ""))
    with pytest.raises(AssertionError, match="hw_adapter._probe_a <-> hw_adapter._probe_b"):
        test_no_two_modules_import_each_other()


def test_the_training_stack_is_imported_lazily_outside_training_code():
    bad = []
    for f in sources():
        me = module_name(f)
        for line, mod, top in imports(f):
            root = mod.split(".")[0]
            if root not in TRAINING:
                continue
            if layer_of(me) in (0, 2, 3) or me.startswith("baselines"):
                bad.append(f"{f.relative_to(ROOT)}:{line}: {me} imports {mod} (the core, baselines, rig "
                           "and identification never need the training stack)")
            elif top and me not in TRAINING_MODULES:
                bad.append(f"{f.relative_to(ROOT)}:{line}: {me} imports {mod} at module level "
                           "(import it inside the function that needs it)")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("source,expected", [
    ("from baselines.pid import PaperPID\n", "imports baselines.pid"),
    ("def f():\n    from hw_adapter.log import TickLog\n", "imports hw_adapter.log"),
    ("from .. import identify\n", "imports mrb_gym.identify"),
])
def test_the_checker_catches_an_upward_import(tmp_path, monkeypatch, source, expected):
    """The rule can fail: a core module importing a controller, the rig (lazily) or identification."""
    fake = ROOT / "mrb_gym" / "envs" / "_layer_probe.py"
    monkeypatch.setattr(f"{__name__}.sources", lambda: [fake])
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: source if self == fake else "")
    with pytest.raises(AssertionError, match=expected):
        test_no_module_imports_a_layer_above_its_own()
