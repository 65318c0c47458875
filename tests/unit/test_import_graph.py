"""The package's import graph has no cycles and no import from a layer up to a layer above
it: every ``import`` and ``from ... import`` of a tessera module, at the top of a file or
inside a function, read from the source (AST)."""

from __future__ import annotations

import ast
import functools
import subprocess
import sys
from pathlib import Path

import tessera

ROOT = Path(tessera.__file__).resolve().parent


def _modules() -> dict[str, Path]:
    out = {}
    for p in ROOT.rglob("*.py"):
        parts = ["tessera", *p.relative_to(ROOT).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    is_pkg = path.name == "__init__.py"
    deps: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            targets = [
                f"{module}.{a.name}" if f"{module}.{a.name}" in mods else module for a in node.names
            ]
        for t in targets:
            while t not in mods and "." in t:
                t = t.rsplit(".", 1)[0]
            if t in mods and t != name and t.startswith("tessera"):
                deps.add(t)
    return deps


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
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

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles() -> None:
    mods = _modules()
    graph = {m: _imports(m, p, mods) for m, p in mods.items()}
    assert len(graph) > 100  # the whole package was read
    assert _cycles(graph) == []


def test_the_check_finds_a_cycle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


# The layers, bottom first (docs/architecture.md, "Layers"): a module may import its own
# layer and the layers below it, never one above. Keys are tessera's top-level packages and
# modules; every one of them is placed (test_every_package_has_a_layer).
LAYERS: list[set[str]] = [
    # the ABI (numpy only) and the plain data everything reads
    {"tessera", "abi", "registry", "errors", "settings", "engine_settings", "lazy"},
    # the scene: its model, the registries whose entries carry its models, the flattening and
    # compiler, assets, file formats and the float64 reference, images and passes
    {
        "scene",
        "shapes",
        "lights",
        "materials",
        "passes",
        "imageio",
        "assets",
        "formats",
        "reference",
        "examples",
    },
    {"device"},  # OpenCL: programs, one device's buffers and launches
    {"schedule"},  # tiles over devices: local, isolated worker, Ray
    # rendering: the engine and what drives it
    {"engine", "render_result", "memory", "estimate", "render", "progressive", "sequence"},
    {"jobs"},  # the job store, results, events, the runner
    {"api"},  # the HTTP service
    {"cli", "bench", "__main__"},  # commands and benchmarks
]
RANK = {name: k for k, layer in enumerate(LAYERS) for name in layer}

# Imports that go up today, each with why; the list may only shrink (test_known_upward_imports_are_real).
KNOWN_UPWARD = {
    ("tessera.assets", "tessera.api.errors"),  # the asset store raises the API's HTTPError
    ("tessera.formats.cs1230.conformance", "tessera.render"),  # the report renders scenes
    ("tessera.progressive", "tessera.bench"),  # image.quality's FLIP error lives in bench/
}


def _top(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def _upward(graph: dict[str, set[str]]) -> set[tuple[str, str]]:
    return {(m, d) for m, deps in graph.items() for d in deps if RANK[_top(d)] > RANK[_top(m)]}


@functools.cache
def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: _imports(m, p, mods) for m, p in mods.items()}


def test_every_package_has_a_layer() -> None:
    assert {_top(m) for m in _modules()} == set(RANK)


def test_no_upward_imports_across_the_layers() -> None:
    assert _upward(_graph()) - KNOWN_UPWARD == set()


def test_known_upward_imports_are_real() -> None:
    assert KNOWN_UPWARD <= _upward(_graph())  # one fixed: drop it from the list


def test_the_check_finds_an_upward_import() -> None:
    graph = {"tessera.scene.bvh": {"tessera.device.layout"}, "tessera.device.runner": set()}
    assert _upward(graph) == {("tessera.scene.bvh", "tessera.device.layout")}


def test_the_abi_imports_nothing_of_tessera() -> None:
    graph = _graph()
    abi = {m for m in graph if _top(m) == "abi"}
    assert abi and all(d in abi for m in abi for d in graph[m])
    # ... at run time too: a fresh interpreter importing it loads no other tessera module.
    code = (
        "import sys, tessera.abi; "
        "print(sorted(m for m in sys.modules if m.startswith('tessera') and "
        "not m.startswith('tessera.abi') and m != 'tessera'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_the_package_does_not_use_the_old_layout_module() -> None:
    # device/layout.py re-exports tessera.abi for code outside the package only.
    graph = _graph()
    assert {m for m, deps in graph.items() if "tessera.device.layout" in deps} == set()
