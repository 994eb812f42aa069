"""The design as the tree shows it: the numerical packages know nothing of the command line."""
import ast
import os

from tests.helpers.cli import ROOT

PACKAGE = os.path.join(ROOT, "taoreg")
# everything but the command lines (app/, the tools' cli.py and __main__.py) and the benchmarks
NUMERICAL = ["fem", "mesh", "inverse", "imaging", "phantom/__init__.py", "phantom/case.py", "phantom/synth.py",
             "compare/__init__.py", "labels.py", "errors.py", "output.py", "parallel.py", "quiet.py"]
# the command lines' prefixes (compare runs taoreg's command line, which is what it compares)
PREFIXES = ("-taoreg_", "-phantom_", "-compare_", "-bench_")


def modules(names):
    for name in names:
        path = os.path.join(PACKAGE, name)
        if os.path.isdir(path):  # and its sub-packages (imaging/landmarks/)
            yield from sorted(os.path.join(d, f) for d, _, files in os.walk(path) for f in files if f.endswith(".py"))
        else:
            yield path


def imported(path):
    """The absolute names of the modules a file imports (relative imports resolved)."""
    tree = ast.parse(open(path).read())
    here = os.path.relpath(path, ROOT)[:-3].replace(os.sep, ".").split(".")
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = here[:len(here) - node.level] if node.level else []
            yield ".".join(base + ([node.module] if node.module else []))


def test_numerical_modules_do_not_import_the_command_line():
    for path in modules(NUMERICAL):
        bad = [m for m in imported(path) if m == "taoreg.app" or m.startswith("taoreg.app.")]
        assert not bad, (path, bad)


def test_numerical_modules_name_no_command_line_option_or_options_file():
    for path in modules(NUMERICAL):
        if path.endswith(os.path.join("compare", "__init__.py")):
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
