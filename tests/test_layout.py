"""The design as the tree shows it: one floor per package, imports only downward and in no
circle, rooms of a bounded size, and numerical packages that know nothing of the command line."""
import ast
import os

from tests.helpers.cli import ROOT

PACKAGE = os.path.join(ROOT, "taoreg")
# everything but the command lines (app/, the tools' cli.py and __main__.py) and the benchmarks
NUMERICAL = ["fem", "mesh", "inverse", "imaging", "phantom/__init__.py", "phantom/anatomy.py", "phantom/simulation.py",
             "phantom/loads.py", "phantom/case.py", "phantom/synth.py", "compare/__init__.py", "compare/baselines",
             "compare/cases.py", "compare/score.py", "compare/run.py", "compare/table.py", "compare/tune.py",
             "compare/taoreg_runs.py", "labels.py", "errors.py", "grid.py", "output", "parallel.py", "quiet.py"]
# the command lines' prefixes (compare runs taoreg's command line, which is what it compares)
PREFIXES = ("-taoreg_", "-phantom_", "-compare_", "-bench_")


def modules(names):
    for name in names:
        path = os.path.join(PACKAGE, name)
        if os.path.isdir(path):  # and its sub-packages (imaging/landmarks/)
            yield from sorted(os.path.join(d, f) for d, _, files in os.walk(path) for f in files if f.endswith(".py"))
        else:
            yield path


def imported(path, names=False):
    """The absolute names of the modules a file imports (relative imports resolved), at module
    level and inside functions alike; with names, `package.name` for each name imported from
    a package instead of the package (the name may be a sub-module: import_graph decides)."""
    tree = ast.parse(open(path).read())
    here = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".").split(".")
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = here[:len(here) - node.level] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            if names:
                yield from (f"{module}.{a.name}" for a in node.names)
            else:
                yield module


# The floors, lowest first: "shared" is taoreg's top-level modules (errors, labels, parallel,
# output, ...); taoreg/__init__.py (the public API) and __main__.py stand on top of them all.
FLOORS = [("shared",), ("mesh",), ("fem",), ("inverse",), ("imaging",), ("app",), ("phantom", "compare", "bench")]
TOP = {"taoreg", "taoreg.__main__"}


def module_name(path):
    name = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".")
    return name[:-len(".__init__")] if name.endswith(".__init__") else name


def import_graph():
    """{module: the taoreg modules it imports}, over every module of the package."""
    paths = {module_name(p): p for p in modules(sorted(os.listdir(PACKAGE)))}
    graph = {}
    for name, path in paths.items():
        targets = set()
        for target in imported(path, names=True):
            while target and target not in paths:  # a name imported from a module: the module
                target = target.rpartition(".")[0]
            if target and target != name:
                targets.add(target)
        graph[name] = targets
    return graph


def floor(name):
    if name in TOP:
        return len(FLOORS)
    parts = name.split(".")
    package = parts[1] if len(parts) > 1 and parts[1] in sum(FLOORS, ()) else "shared"
    return next(i for i, f in enumerate(FLOORS) if package in f)


def upward_imports(graph):
    return sorted((a, b) for a, targets in graph.items() for b in targets if floor(b) > floor(a))


def circles(graph):
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_imports_run_only_downward():
    graph = import_graph()
    assert len(graph) > 60 and {"taoreg.mesh.tetmesh", "taoreg.app.startup"} <= set(graph)
    assert not upward_imports(graph)


def test_no_import_circle():
    assert not circles(import_graph())


def test_the_layout_checks_can_fail():
    graph = {"taoreg.mesh.labels": {"taoreg.imaging.grid"}, "taoreg.imaging.grid": set(),
             "taoreg.fem.forward": {"taoreg.fem.hyperelastic"}, "taoreg.fem.hyperelastic": {"taoreg.fem.forward"},
             "taoreg.errors": set(), "taoreg.app.run": {"taoreg.errors"}, "taoreg.bench.forward": {"taoreg.fem.forward"}}
    assert upward_imports(graph) == [("taoreg.mesh.labels", "taoreg.imaging.grid")]
    assert circles(graph) == [["taoreg.fem.forward", "taoreg.fem.hyperelastic"]]
    assert [floor(m) for m in ("taoreg.errors", "taoreg.mesh", "taoreg.compare.tune", "taoreg")] == [0, 1, 6, 7]


# The rooms' sizes: a module does one job, a package's __init__ holds its docstring, public
# imports and __all__ (taoreg/__init__.py, the public API's lazy table, apart), a function
# one named step.  Declarative tables are exempt.
MAX_MODULE_LINES, MAX_INIT_LINES, MAX_FUNCTION_LINES = 400, 60, 60
TABLES = {("app/table.py", "taoreg_options")}


def test_rooms_of_a_bounded_size():
    long_modules, long_inits, long_functions = [], [], []
    for path in modules(sorted(os.listdir(PACKAGE))):
        rel = os.path.relpath(path, PACKAGE)
        lines = open(path).read().count("\n")
        if rel.endswith("__init__.py") and rel != "__init__.py" and lines > MAX_INIT_LINES:
            long_inits.append((rel, lines))
        if lines > MAX_MODULE_LINES:
            long_modules.append((rel, lines))
        for node in ast.walk(ast.parse(open(path).read())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and (rel, node.name) not in TABLES:
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long_functions.append((rel, node.name, length))
    assert not long_modules, long_modules
    assert not long_inits, long_inits
    assert not long_functions, long_functions


def test_numerical_modules_do_not_import_the_command_line():
    for path in modules(NUMERICAL):
        bad = [m for m in imported(path) if m == "taoreg.app" or m.startswith("taoreg.app.")]
        assert not bad, (path, bad)


def test_numerical_modules_name_no_command_line_option_or_options_file():
    for path in modules(NUMERICAL):
        if path.endswith(os.path.join("compare", "taoreg_runs.py")):
            continue  # it drives taoreg's command line as a user does
        text = open(path).read()
        found = [p for p in PREFIXES + ("options/",) if p in text]
        assert not found, (path, found)
    # the check can fail: the command line's own modules do name options
    assert "-taoreg_" in open(os.path.join(PACKAGE, "app", "modes.py")).read()


def test_the_readme_tells_the_story_of_the_tree():
    """Every sub-package of taoreg is introduced in the README's "How it works"."""
    readme = open(os.path.join(ROOT, "README.md")).read()
    section = readme[readme.index("## How it works"):]
    section = section[:section.index("\n## ", 1)]
    packages = sorted(d for d in os.listdir(PACKAGE) if os.path.isfile(os.path.join(PACKAGE, d, "__init__.py")))
    assert len(packages) >= 8
    missing = [p for p in packages if f"`{p}/`" not in section]
    assert not missing, missing
