"""The command line and options files read as PETSc 3.18 reads them, before PETSc starts:
what PETSc would refuse (a page of diagnostics), crash on or silently misread is one line."""
import pytest

from taoreg.app.startup import check_arguments
from taoreg.app.syntax import StartupError
from tests.helpers.cli import run_taoreg


@pytest.fixture
def here(tmp_path, monkeypatch):
    """A clean folder as the current one: no petscrc, no PETSC_OPTIONS."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("PETSC_OPTIONS", raising=False)
    monkeypatch.delenv("PETSC_OPTIONS_YAML", raising=False)
    return tmp_path


def refused(argv):
    with pytest.raises(StartupError) as e:
        check_arguments(["taoreg", *argv])
    return str(e.value)


def options_file(folder, text, name="run.opts"):
    path = folder / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("line, message", [
    ("-x 6 7", "line 2: unexpected word '7' after -x 6: an option takes one value (write a list as one word: 6,7)"),
    ("-taoreg_moving_mesh /tmp/a b.msh", "unexpected word 'b.msh' after -taoreg_moving_mesh /tmp/a: an option takes "
                                         "one value (a value with spaces goes in double quotes)"),
    ("alias -x", "line 2: 'alias' needs two options, alias -new -old (found 'alias -x')"),
    ("-", "line 2: '-' is not an option"),
    ("!x 1", "line 2: expected '-option value', found '!x'"),
    ("-x -y", "line 2: two options on one line (-x -y)"),
    ('-taoreg_label_names "1:a#b"', "line 2: a double quote without its closing one (a '#' starts a comment"),
    ('-x a"b', "line 2: a double quote inside 'a\"b'"),
    ("-options_file", "line 2: -options_file needs a file name"),
    ("-options_file_yaml missing.yaml", "YAML options file missing.yaml does not exist"),
    ("-options_file ${TAOREG_NOT_SET}/x.opts", "names ${TAOREG_NOT_SET}, which is not set in the environment"),
    # a variable that names itself: PETSc (and a reader like it) would expand it for ever
    ("-options_file ${TAOREG_SELF}", "expands to more than PETSc's 4095 characters (does ${TAOREG_SELF} name itself?)"),
    ("-prefix_push elast_\n-ksp_rtol 1e-8", "line 2: -prefix_push elast_ is never popped"),
    ("-prefix_pop", "line 2: -prefix_pop without a -prefix_push before it"),
    ("-taoreg_E0 10 # a comment\n-taoreg_E0 12 3", "line 3: unexpected word '3' after -taoreg_E0 12"),
])
def test_an_options_file_petsc_would_refuse_or_misread(here, line, message, monkeypatch):
    monkeypatch.setenv("TAOREG_SELF", "${TAOREG_SELF}${TAOREG_SELF}")
    path = options_file(here, "# a run\n" + line + "\n")
    text = refused(["-options_file", path])
    assert text.startswith(f"options file {path}, line ") or text.startswith("YAML options file"), text
    assert message in text, text


def test_an_options_file_petsc_reads(here):
    # quotes around a value with spaces, comments anywhere, tabs, aliases (from the file's
    # first line), negative numbers, pushed prefixes, nested files relative to the folder
    (here / "inner.opts").write_text("-taoreg_quiet\n")
    (here / "run.yaml").write_text("taoreg:\n  mode: forward\n")
    path = options_file(here, '# comment\n  -taoreg_moving_mesh "my mesh.msh" # here\n\t-taoreg_rms_tol\t-1\n'
                              "-E 5\nalias -E -taoreg_E0\n-prefix_push elast_\n-ksp_rtol 1e-8\n-prefix_pop\n"
                              '-taoreg_label_names ""\n-options_file inner.opts\n-options_file_yaml run.yaml\n\n')
    assert check_arguments(["taoreg", "-options_file", path]) == ["taoreg", "-options_file", path]


def test_a_nested_file_is_read_from_the_current_folder(here):
    """PETSc opens a relative -options_file named inside a file from the current folder, not
    from beside that file: the file beside it is named, not taken."""
    sub = here / "sub"
    sub.mkdir()
    (sub / "inner.opts").write_text("-taoreg_quiet\n")
    path = options_file(sub, "-options_file inner.opts\n", "outer.opts")
    text = refused(["-options_file", path])
    assert "options file inner.opts" in text and "does not exist in the current folder" in text
    assert str(sub / "inner.opts") in text


@pytest.mark.parametrize("argv, message", [
    (["-taoreg_fixed_labels", "5", "3"],
     "unexpected word '3' after -taoreg_fixed_labels 5: an option takes one value (write a list as one word: 5,3)"),
    (["-taoreg_quiet", "-taoreg_output", "a b", "c"], "unexpected word 'c' after -taoreg_output a b"),
    (["-taoreg_E0", "10", "-", "-taoreg_quiet"], "unexpected word '-' after -taoreg_E0 10"),
    (["-options_file", "a.opts", "b.opts"], "options file a.opts does not exist"),
    (["-prefix_pop"], "-prefix_pop without a -prefix_push before it"),
    (["-prefix_push", "elast_", "-ksp_rtol", "1e-8"], "-prefix_push elast_ is never popped"),
    (["--taoreg_quiet"], "'--taoreg_quiet' has two dashes"),
    (["-options_string_yaml", "taoreg: [1, 2"], "-options_string_yaml, line 2: not valid YAML"),
])
def test_every_word_is_an_option_or_its_value(here, argv, message):
    assert message in refused(argv)


def test_values_that_look_like_options(here):
    # numbers are values (-1, -inf), and a lone '-' is the value of an option that has none yet
    argv = ["taoreg", "-taoreg_rms_tol", "-1", "-taoreg_E0", "-inf", "-taoreg_output", "-", "-taoreg_quiet"]
    assert check_arguments(argv) == argv


def test_petsc_options_and_petscrc_are_checked(here, monkeypatch):
    monkeypatch.setenv("PETSC_OPTIONS", "-elast_ksp_rtol 1e-8 2")
    assert refused([]) == "PETSC_OPTIONS: unexpected word '2' after -elast_ksp_rtol 1e-8: an option takes one value " \
                          "(write a list as one word: 1e-8,2)"
    monkeypatch.setenv("PETSC_OPTIONS", '-elast_ksp_monitor -elast_ksp_view "ascii:a b.txt"')
    check_arguments(["taoreg"])
    (here / ".petscrc").write_text("-x 1 2\n")  # ~/.petscrc (HOME is here), then ./.petscrc
    assert refused([]).startswith(f"options file {here / '.petscrc'}, line 1: unexpected word '2'")
    check_arguments(["taoreg", "-skip_petscrc"])  # PETSc does not read it then


@pytest.mark.parametrize("in_file", [True, False])
def test_one_line_before_petsc_starts(tmp_path, in_file):
    args = ["-taoreg_fixed_labels", "5", "3"]
    where = ""
    if in_file:
        path = options_file(tmp_path, " ".join(args) + "\n")
        args, where = ["-options_file", path], f"options file {path}, line 1: "
    r = run_taoreg(args, cwd=str(tmp_path), timeout=60)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.splitlines() == [f"taoreg: error: {where}unexpected word '3' after -taoreg_fixed_labels 5: an "
                                     f"option takes one value (write a list as one word: 5,3)"], r.stderr
