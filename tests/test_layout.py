"""The layout keeps its layers: imports point down only, no cycles, short files and functions.

Read from the sources' syntax trees (nothing is imported), so a violation fails here with the
file and line, before it turns into a cycle at run time. The layers are documented in
docs/architecture.md.
"""

from __future__ import annotations

import ast
import dataclasses
import os
import subprocess
import sys

import pytest

from oxe_pipeline.core import paths

PACKAGES = ("oxe_pipeline", "standardizers", "mixtures", "octo_train")

CORE, IO, STATS = "oxe_pipeline.core", "oxe_pipeline.io", "oxe_pipeline.stats"
CONVERT, STREAM, SYNTH, APP = (
    "oxe_pipeline.convert",
    "oxe_pipeline.stream",
    "oxe_pipeline.synth",
    "oxe_pipeline.app",
)
# layer -> the other layers it may import, lowest first (docs/architecture.md draws this)
ALLOWED: dict[str, set[str]] = {
    CORE: set(),
    "standardizers": {CORE},
    IO: {CORE},
    STATS: {CORE, IO, "standardizers"},
    CONVERT: {CORE, IO, STATS, "standardizers"},
    "mixtures": {CORE, IO, STATS, "standardizers"},
    STREAM: {CORE, IO, STATS, "mixtures"},
    SYNTH: {CORE, IO, "standardizers"},
    "oxe_pipeline.lerobot": {CORE, IO, STATS, "standardizers", STREAM, CONVERT},
    "octo_train": {CORE, STREAM},
    APP: {CORE, IO, STATS, CONVERT, "mixtures", STREAM, SYNTH, "standardizers", "octo_train"}
    | {"oxe_pipeline.lerobot"},
}
MAX_INNER_IMPORTS = 15  # project imports inside functions, each with a reason on its line
MAX_FILE_LINES = 450
MAX_FUNCTION_LINES = 100


@dataclasses.dataclass(frozen=True)
class Import:
    module: str  # the importing module
    target: str  # the imported project module (or package)
    line: int
    top_level: bool
    text: str  # the source line, for messages and the reason comment


def _module_name(path: str) -> str:
    rel = os.path.relpath(path, paths.REPO_ROOT)[: -len(".py")].split(os.sep)
    return ".".join(rel[:-1] if rel[-1] == "__init__" else rel)


def _sources() -> dict[str, str]:
    out = {}
    for package in PACKAGES:
        for root, dirs, names in os.walk(os.path.join(paths.REPO_ROOT, package)):
            dirs[:] = [d for d in dirs if d != "__pycache__"]
            for name in names:
                if name.endswith(".py"):
                    out[os.path.join(root, name)] = _module_name(os.path.join(root, name))
    return out


def _targets(node: ast.AST, module: str, modules: set[str]) -> list[str]:
    """Project modules an import statement names: ``from a.b import c`` is module a.b.c when that
    is a module, else a.b."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names if a.name.split(".")[0] in PACKAGES]
    if not isinstance(node, ast.ImportFrom):
        return []
    base = node.module or ""
    if node.level:  # relative: resolve against this module's package
        parts = module.split(".")
        base = ".".join(parts[: len(parts) - node.level] + ([base] if base else []))
    if base.split(".")[0] not in PACKAGES:
        return []
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]


def _imports() -> list[Import]:
    sources = _sources()
    modules = set(sources.values())
    out = []
    for path, module in sources.items():
        with open(path) as f:
            text = f.read()
        lines = text.splitlines()
        tree = ast.parse(text)
        top = {id(n) for n in tree.body}
        guarded = {  # `if TYPE_CHECKING:` blocks import nothing at run time
            id(n)
            for stmt in tree.body
            if isinstance(stmt, ast.If) and "TYPE_CHECKING" in ast.unparse(stmt.test)
            for n in ast.walk(stmt)
        }
        for node in ast.walk(tree):
            if id(node) in guarded:
                continue
            for target in _targets(node, module, modules):
                out.append(
                    Import(module, target, node.lineno, id(node) in top, lines[node.lineno - 1])
                )
    return out


def layer_of(module: str) -> str | None:
    """The layer a module belongs to: the longest layer name that prefixes it."""
    best = None
    for layer in ALLOWED:
        if (module == layer or module.startswith(layer + ".")) and len(layer) > len(best or ""):
            best = layer
    return best


def test_every_module_has_a_layer():
    unplaced = sorted(
        m for m in set(_sources().values()) if layer_of(m) is None and m != "oxe_pipeline"
    )
    assert not unplaced, f"modules outside every layer (add them to one): {unplaced}"


def test_imports_point_down_the_layers():
    wrong = []
    for imp in _imports():
        src, dst = layer_of(imp.module), layer_of(imp.target)
        if src is None or dst is None or src == dst:
            continue
        if dst not in ALLOWED[src]:
            wrong.append(f"{imp.module}:{imp.line} ({src}) imports {imp.target} ({dst})")
    assert not wrong, "imports against the layer direction:\n" + "\n".join(wrong)


def test_no_import_cycle_between_modules():
    graph: dict[str, set[str]] = {}
    for imp in _imports():
        if imp.top_level and imp.target != imp.module:
            graph.setdefault(imp.module, set()).add(imp.target)
    # a package's __init__ importing its own submodules is how re-exports work, not a cycle
    for module, targets in graph.items():
        graph[module] = {t for t in targets if not t.startswith(module + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            pytest.fail("import cycle: " + " -> ".join(cycle))


def test_project_imports_sit_at_the_top_of_files():
    inner = list({(i.module, i.line): i for i in _imports() if not i.top_level}.values())
    listing = "\n".join(f"  {i.module}:{i.line}: {i.text.strip()}" for i in inner)
    assert len(inner) <= MAX_INNER_IMPORTS, (
        f"{len(inner)} project imports inside functions (at most {MAX_INNER_IMPORTS}):\n{listing}"
    )
    unexplained = [i for i in inner if "#" not in i.text]
    assert not unexplained, "an import inside a function says why on its line:\n" + "\n".join(
        f"  {i.module}:{i.line}: {i.text.strip()}" for i in unexplained
    )


def test_files_and_functions_are_short():
    long_files, long_functions = [], []
    for path, module in _sources().items():
        with open(path) as f:
            text = f.read()
        if text.count("\n") > MAX_FILE_LINES:
            long_files.append(f"{module}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long_functions.append(f"{module}.{node.name} (line {node.lineno}): {n} lines")
    assert not long_files, f"files over {MAX_FILE_LINES} lines: {long_files}"
    assert not long_functions, f"functions over {MAX_FUNCTION_LINES} lines: {long_functions}"


def test_layer_rule_catches_a_violation(tmp_path):
    """The checker itself: a core module importing the stream is reported."""
    assert layer_of("oxe_pipeline.core.schema") == CORE
    assert layer_of("oxe_pipeline.stream.manifest") == STREAM
    assert STREAM not in ALLOWED[CORE]
    assert "octo_train" not in ALLOWED[STREAM]
    tree = ast.parse("from oxe_pipeline.stream import manifest\n")
    modules = {"oxe_pipeline.stream", "oxe_pipeline.stream.manifest"}
    assert _targets(tree.body[0], "oxe_pipeline.core.x", modules) == [
        "oxe_pipeline.stream.manifest"
    ]


def test_cli_imports_no_heavy_library():
    """`oxe --help` stays fast because importing the CLI loads no TensorFlow, JAX, Beam or
    matplotlib (`make bench` times it)."""
    code = (
        "import sys\n"
        "from oxe_pipeline.app import cli\n"
        "print([m for m in ('tensorflow', 'jax', 'apache_beam', 'matplotlib') if m in sys.modules])"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "[]", f"importing the CLI loads {proc.stdout.strip()}"


def _is_command(node: ast.AST) -> bool:
    """A click command or group: registered by its decorator, never called by name."""
    return any(
        "command" in ast.unparse(d) or "group" in ast.unparse(d)
        for d in getattr(node, "decorator_list", [])
    )


def test_no_public_function_or_class_is_dead_code():
    """Every public top-level function and class of the packages is used somewhere (code,
    tests, benchmarks or scripts) besides its own definition."""
    import collections
    import re

    texts = {}
    for top in (
        "oxe_pipeline",
        "octo_train",
        "standardizers",
        "mixtures",
        "tests",
        "benchmarks",
        "scripts",
    ):
        for root, _, names in os.walk(os.path.join(paths.REPO_ROOT, top)):
            for name in names:
                if name.endswith(".py"):
                    with open(os.path.join(root, name)) as f:
                        texts[os.path.join(root, name)] = f.read()
    words = collections.Counter(w for t in texts.values() for w in re.findall(r"\w+", t))
    dead = []
    for path, module in _sources().items():
        for node in ast.parse(texts[path]).body:
            if not isinstance(node, (ast.FunctionDef, ast.ClassDef)) or node.name.startswith("_"):
                continue
            if _is_command(node):
                continue
            if words[node.name] <= 1:  # whole-word occurrences, the definition included
                dead.append(f"{module}.{node.name} (line {node.lineno})")
    assert not dead, f"defined and never used: {dead}"
