"""PETSc's syntax of options (taoreg.app.syntax)."""
from taoreg.app.syntax import valid_key


def test_petsc_option_names():
    assert valid_key("-taoreg_E0") and valid_key("-x") and valid_key("--x") and valid_key("-infx")
    for value in ("-1", "-", "--", "-inf", "-nan", "-Infinity", "-nan(1)", "5", "", "-.5"):
        assert not valid_key(value), value
