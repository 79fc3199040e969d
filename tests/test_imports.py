"""The package's modules import each other without cycles and only downwards, function-level
imports included; only evaluation and the simulated observer read a clip's truth.

A cycle (a imports b, b imports a, even inside a function) makes the import order matter and the
layering unreadable: every egoloc module's imports are parsed (not executed) into a graph and its
strongly connected components must all be single modules. The layers (`LAYERS`) go from the
records and readers at the bottom to the command line at the top; a module imports its own
package and the packages of lower layers, never a higher one nor a sibling on its own layer, so
a stage is readable (and testable) without what is built on it."""
from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "egoloc"

#: egoloc's top-level modules and packages, lowest layer first ("egoloc": the package itself, its
#: version); a module of a package named on its own ("report.html") has its own layer. One
#: layer's members are independent of each other.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("egoloc", "errors", "_native", "grid", "sampling", "colors"),
    ("inputs", "cache", "registry", "hfmodels", "result", "_o3d", "interrupts"),
    ("video", "pool"),
    ("runner.executor",),                 # in order, worker processes or Ray: the batch's and evaluation's
    ("clip",),
    ("hands", "report"),                  # report: plots and segments of result records
    ("synth",),
    ("motion", "vlm", "adapters"),
    ("stages",),                          # the track and the VLM client of a clip
    ("localize",),
    ("pipeline",),                        # one clip: track -> localize -> assemble -> write
    ("evaluate", "review", "report.html"),   # the HTML report reads localize's confidence caution
    ("runner",),                          # jobs, executor, progress, batch outputs
    ("batch",),                           # the runner's names under their first published module
    ("commands",),
    ("cli",),
    ("__main__",),
)

#: the modules that may read a clip's truth (annotation.json, gt/), and why; DESIGN.md section 3:
#: nothing that localizes or tracks reads it
MAY_READ_TRUTH = {
    "egoloc.clip": "defines load_annotation",
    "egoloc.evaluate": "scoring, and the truth a result records after the method has decided",
    "egoloc.vlm.sim": "the simulated observer",
    "egoloc.motion.check": "the tracker's check against synthetic gt/ (python -m; the tracker never imports it)",
    "egoloc.adapters": "convert writes a clip's annotation, then reads it back to validate it",
    "egoloc.synth": "makes the synthetic clips and their truth (and their contact sheets)",
    "egoloc.commands.synth": "the synth command reports the clips it made",
    "egoloc.commands.demo": "makes the demo clips (reused when they exist)",
    "egoloc.review.export": "writes the reviewed frames as annotation.json",
}
TRUTH_NAMES = ("load_annotation", "parse_annotation")


def module_files(pkg: Path = PKG) -> dict[str, tuple[Path, bool]]:
    """Dotted name -> (file, is a package's __init__)."""
    out = {}
    for p in sorted(pkg.rglob("*.py")):
        parts = list(p.relative_to(pkg.parent).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        out[".".join(parts[:-1] if is_pkg else parts)] = (p, is_pkg)
    return out


def import_graph(mods: dict[str, tuple[Path, bool]], root: str = "egoloc") -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere in its file. `from X import Y` is an
    edge to X.Y when that is a module, else to X."""
    graph: dict[str, set[str]] = {}
    for name, (path, is_pkg) in mods.items():
        here = name if is_pkg else name.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here.split(".")[: len(here.split(".")) - node.level + 1]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                for a in node.names:
                    deps.add(f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod)
        graph[name] = {d for d in deps if d in mods and d != name and d.split(".")[0] == root}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop()
                    on.discard(x)
                    comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_the_cycle_finder_finds_cycles_through_function_level_imports(tmp_path):
    pkg = tmp_path / "toy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from . import b\n")
    (pkg / "b.py").write_text("def f():\n    from .c import g\n    return g\n")
    (pkg / "c.py").write_text("def g():\n    from .a import b\n")
    (pkg / "d.py").write_text("from .a import b\nimport toy.c\n")
    g = import_graph(module_files(pkg), root="toy")
    assert g["toy.b"] == {"toy.c"} and g["toy.d"] == {"toy.a", "toy.c"}
    assert cycles(g) == [["toy.a", "toy.b", "toy.c"]]
    (pkg / "c.py").write_text("def g():\n    pass\n")
    assert cycles(import_graph(module_files(pkg), root="toy")) == []


def test_no_import_cycles_between_egoloc_modules():
    mods = module_files()
    assert "egoloc.motion.pipeline" in mods and "egoloc.motion.rgb3d" in mods
    found = cycles(import_graph(mods))
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def unit(module: str, root: str = "egoloc", layers=LAYERS) -> str:
    """The entry of `layers` a module belongs to: the longest one naming it or a package above it
    ("egoloc.localize.api" -> "localize", "egoloc.report.html" -> "report.html"); else its
    top-level name."""
    parts = module.split(".")[1:] or [root]
    names = {u for layer in layers for u in layer}
    return next((".".join(parts[:k]) for k in range(len(parts), 0, -1) if ".".join(parts[:k]) in names), parts[0])


#: imports upwards that are allowed, and why: the Python API's `locate` stays where users import
#: it from (`from egoloc.localize import locate`) and calls the pipeline when called
FACADES = {("egoloc.localize.api", "egoloc.pipeline"): "egoloc.localize.locate is egoloc.pipeline.run_clip"}


def upward_imports(graph: dict[str, set[str]], layers=LAYERS, root: str = "egoloc", allowed=FACADES) -> list[str]:
    """Every import of a module from a package on its own layer or a higher one ("a -> b"),
    except the `allowed` (module, module) edges."""
    level = {u: i for i, layer in enumerate(layers) for u in layer}
    out = []
    for a in sorted(graph):
        for b in sorted(graph[a]):
            ua, ub = unit(a, root, layers), unit(b, root, layers)
            if ua != ub and level[ub] >= level[ua] and (a, b) not in allowed:
                out.append(f"{a} -> {b}")
    return out


def test_the_layer_check_finds_imports_upwards_and_between_siblings(tmp_path):
    pkg = tmp_path / "toy"
    (pkg / "high").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "low.py").write_text("def f():\n    from .high.x import g\n")     # function-level, upwards
    (pkg / "side.py").write_text("from . import low\n")
    (pkg / "peer.py").write_text("import toy.side\n")                      # a sibling on its own layer
    (pkg / "high" / "__init__.py").write_text("")
    (pkg / "high" / "x.py").write_text("from ..low import f\nfrom . import y\n")
    (pkg / "high" / "y.py").write_text("")
    layers = (("toy", "low"), ("side", "peer"), ("high",))
    g = import_graph(module_files(pkg), root="toy")
    assert upward_imports(g, layers, root="toy") == ["toy.low -> toy.high.x", "toy.peer -> toy.side"]
    (pkg / "low.py").write_text("")
    (pkg / "peer.py").write_text("import toy.low\n")
    assert upward_imports(import_graph(module_files(pkg), root="toy"), layers, root="toy") == []


def test_every_module_imports_only_lower_layers():
    mods = module_files()
    placed = [u for layer in LAYERS for u in layer]
    assert len(placed) == len(set(placed))
    assert {unit(m) for m in mods} == set(placed), "place each new top-level module or package in LAYERS"
    assert unit("egoloc.report.html") == "report.html" and unit("egoloc.report.plot") == "report"
    g = import_graph(mods)
    found = upward_imports(g)
    assert not found, "imports from a higher layer (or a sibling): " + "; ".join(found)
    # what the layers rule out: the observer scoring through evaluation, evaluation through the batch
    for a, b in (("egoloc.vlm.sim", "egoloc.evaluate.truth"), ("egoloc.evaluate.run", "egoloc.runner.batch")):
        assert upward_imports({**g, a: g[a] | {b}}) == [f"{a} -> {b}"]


def _reads_truth(path: Path) -> list[str]:
    """What in a module's code reads a clip's truth: the annotation readers by name, and the
    gt/ folder or annotation.json named as a path's part (docstrings aside)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    docs = {id(n.body[0].value) for n in ast.walk(tree)
            if isinstance(n, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))
            and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    out = []
    for n in ast.walk(tree):
        name = (n.id if isinstance(n, ast.Name) else n.attr if isinstance(n, ast.Attribute)
                else n.name if isinstance(n, ast.alias) else None)
        if name in TRUTH_NAMES:
            out.append(name)
        elif isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs:
            if n.value in ("gt", "annotation.json") or n.value.startswith("gt/"):   # a path's part, not a message
                out.append(repr(n.value[:40]))
    return out


def test_only_evaluation_and_the_simulated_observer_read_the_truth(tmp_path):
    def allowed(module: str) -> bool:
        return any(module == m or module.startswith(m + ".") for m in MAY_READ_TRUTH)

    found = {m: hits for m, (p, _) in module_files().items() if not allowed(m) and (hits := _reads_truth(p))}
    assert not found, f"modules that localize or track read the truth (DESIGN.md section 3): {found}"
    assert _reads_truth(PKG / "vlm" / "sim.py") and _reads_truth(PKG / "evaluate" / "truth.py")
    probe = tmp_path / "probe.py"
    probe.write_text('"""Never reads annotation.json."""\n'
                     "def f(clip):\n    from ..clip import load_annotation\n    return load_annotation(clip)\n"
                     "def g(p):\n    return p / 'gt' / 'speed.npy', (p / 'annotation.json').read_text()\n")
    assert sorted(_reads_truth(probe)) == ["'annotation.json'", "'gt'", "load_annotation", "load_annotation"]
