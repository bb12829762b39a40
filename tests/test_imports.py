"""The package's import graph, read from the source (AST, nothing is imported): no cycles between
modules, no import against the layer order, and loading a job file imports no heavy library.

Every ``import``/``from ... import`` of a ``hahoi_batch`` module counts, at module level or inside a
function (a lazy import is still a dependency), except those under ``if TYPE_CHECKING:`` (never
run). An import names the module it loads (``from hahoi_batch.export import arrow`` ->
``hahoi_batch.export.arrow``; ``from hahoi_batch import __version__`` -> ``hahoi_batch``); the parent
packages Python runs on the way are not counted, so a package ``__init__`` that imports its own
submodules is no cycle.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "hahoi_batch"

LAYERS: tuple[tuple[str, ...], ...] = (
    # base: the version, file and schema utilities, the dataset's layout, the config base classes,
    # local or object-store roots, the in-memory structures and video decoding
    ("hahoi_batch", "hahoi_batch.atomic", "hahoi_batch.configbase", "hahoi_batch.schema", "hahoi_batch.layout", "hahoi_batch.storage",
     "hahoi_batch.structures", "hahoi_batch.npz", "hahoi_batch.video"),
    ("hahoi_batch.geometry",),  # rotations, metrics, rendering
    ("hahoi_batch.bodies",),  # body models
    ("hahoi_batch.perception",),  # detectors, masks, object tracking (and their configs)
    ("hahoi_batch.fitting",),  # the human fit (and its configs)
    ("hahoi_batch.contact",),  # contact proposals and the interaction optimisation
    ("hahoi_batch.synth",),  # synthetic motions and rendered benchmark videos
    ("hahoi_batch.stages",),  # the per-sequence stages and their configs
    ("hahoi_batch.dataset",),  # the dataset reader
    ("hahoi_batch.export",),  # the dataset writer (its USD scenes replay through the reader)
    ("hahoi_batch.validate", "hahoi_batch.evaluate", "hahoi_batch.inspect", "hahoi_batch.behave",
     "hahoi_batch.review"),  # tools on datasets: validation, scores, summaries, previews and the report
    ("hahoi_batch.corpus", "hahoi_batch.config"),  # the job: corpus and the composition of the stage configs
    ("hahoi_batch.runner",),  # local and Ray execution of a job
    ("hahoi_batch.cli",),
)
"""Lower layers first. A module may import its own layer and the layers before it. An entry names a
module or a package (all its modules); the bare package name is its ``__init__`` only."""

KNOWN_EXCEPTIONS: frozenset[tuple[str, str]] = frozenset({
    # The reader still takes the Arrow row conversion from the writer; it is moving below it.
    # Remove this edge when it goes.
    ("hahoi_batch.dataset", "hahoi_batch.export.arrow"),
    # The renderer writes its ground truth as a dataset through the writer.
    ("hahoi_batch.synth.video", "hahoi_batch.export.shard"),
})
"""(importer, imported) edges that go against ``LAYERS`` today and are left out of both checks.
Only ever shrink this set: a test fails on an entry that is no longer needed."""

HEAVY = ("cv2", "torch", "av", "warp", "newton", "mujoco", "trimesh", "pxr", "ray", "scipy", "pyarrow")


def _modules() -> dict[str, tuple[Path, bool]]:
    """Module name -> (file, is a package) for every module of the package."""
    out = {}
    for path in sorted((ROOT / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_package else parts)] = (path, is_package)
    return out


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _imports(nodes):
    """Every Import / ImportFrom among ``nodes`` or inside them, except under ``if TYPE_CHECKING:``."""
    for node in nodes:
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        elif isinstance(node, ast.If) and _is_type_checking(node.test):
            yield from _imports(node.orelse)
        else:
            yield from _imports(ast.iter_child_nodes(node))


def import_graph() -> dict[str, dict[str, int]]:
    """importer -> {imported module: line of its first import}, package-internal imports only."""
    modules = _modules()

    def existing(name: str) -> str:
        while name not in modules:  # an attribute of a module, or a module that does not exist
            name = name.rpartition(".")[0]
        return name

    graph = {}
    for name, (path, is_package) in modules.items():
        package = name if is_package else name.rpartition(".")[0]
        edges: dict[str, int] = {}
        for node in _imports([ast.parse(path.read_text(encoding="utf-8"), str(path))]):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(anchor + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            for target in targets:
                if target == PACKAGE or target.startswith(PACKAGE + "."):
                    target = existing(target)
                    if target != name:
                        edges.setdefault(target, node.lineno)
        graph[name] = edges
    return graph


def layer_of(module: str) -> int | None:
    """Index into LAYERS of the most specific entry naming ``module`` (None: unlisted)."""
    best = None
    for i, layer in enumerate(LAYERS):
        for entry in layer:
            if module == entry or (entry != PACKAGE and module.startswith(entry + ".")):
                if best is None or len(entry) > best[1]:
                    best = (i, len(entry))
    return None if best is None else best[0]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _violations(graph) -> dict[tuple[str, str], int]:
    """(importer, imported) -> line, for every import of a later layer."""
    return {(a, b): line for a, edges in graph.items() for b, line in edges.items()
            if layer_of(b) is not None and layer_of(a) is not None and layer_of(b) > layer_of(a)}


def test_every_module_has_a_layer():
    unlisted = sorted(m for m in _modules() if layer_of(m) is None)
    assert not unlisted, f"modules missing from LAYERS in {Path(__file__).name}: {unlisted}"


def test_no_import_cycles():
    graph = {a: {b for b in edges if (a, b) not in KNOWN_EXCEPTIONS} for a, edges in import_graph().items()}
    cycles = _cycles(graph)
    assert not cycles, "import cycles between modules:\n" + "\n".join(" <-> ".join(c) for c in cycles)


def test_imports_follow_the_layers():
    graph = import_graph()
    new = {edge: line for edge, line in _violations(graph).items() if edge not in KNOWN_EXCEPTIONS}
    assert not new, "imports of a later layer (see LAYERS):\n" + "\n".join(
        f"{a} (line {line}) imports {b}" for (a, b), line in sorted(new.items()))


def test_known_exceptions_are_still_needed():
    stale = sorted(KNOWN_EXCEPTIONS - set(_violations(import_graph())))
    assert not stale, f"no longer imported against the layers, remove from KNOWN_EXCEPTIONS: {stale}"


def test_the_graph_sees_lazy_imports_and_skips_type_checking_ones():
    tree = ast.parse("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import a\nelse:\n    import b\n"
                     "def f():\n    import c\n")
    assert sorted(n.names[0].name for n in _imports([tree]) if isinstance(n, ast.Import)) == ["b", "c"]


def test_loading_a_job_imports_no_heavy_library():
    code = (
        "import json, sys\n"
        "from hahoi_batch.config import dump_job, load_job\n"
        "for path in sys.argv[1:]:\n"
        "    dump_job(load_job(path))\n"
        f"print(json.dumps(sorted(m for m in sys.modules if m.partition('.')[0] in {HEAVY!r})))\n"
    )
    jobs = [str(ROOT / "jobs" / name) for name in ("demo.yaml", "cluster.yaml")]
    done = subprocess.run([sys.executable, "-c", code, *jobs], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == []
