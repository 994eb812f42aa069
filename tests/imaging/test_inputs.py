"""RegistrationInputs, what register_images takes: checked when made, before any file is
read, and every field says what it holds."""
import ast
import inspect
from dataclasses import fields

import pytest

from taoreg.errors import InputError
from taoreg.imaging import inputs
from taoreg.imaging.inputs import OUTSIDE_MESH, RegistrationInputs


def test_outside_mesh_is_checked_when_made():
    given = RegistrationInputs("moving.nii.gz", "reference.nii.gz")  # no file is read: they need not exist
    assert given.outside_mesh == OUTSIDE_MESH[0] == "extend" and given.moving_image is None
    assert RegistrationInputs(None, None, outside_mesh="identity").outside_mesh == "identity"
    with pytest.raises(InputError) as e:
        RegistrationInputs("moving.nii.gz", "reference.nii.gz", outside_mesh="zero")
    assert e.value.marked == "`outside_mesh` must be one of extend, identity, not 'zero'" and e.value.collective
    with pytest.raises(TypeError):
        RegistrationInputs("moving.nii.gz")  # both label images are named


def test_every_field_has_a_docstring():
    tree = ast.parse(inspect.getsource(inputs))
    body = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "RegistrationInputs").body
    documented = {a.target.id for a, d in zip(body, body[1:]) if isinstance(a, ast.AnnAssign)
                  and isinstance(d, ast.Expr) and isinstance(d.value, ast.Constant) and isinstance(d.value.value, str)
                  and len(d.value.value) > 40}
    assert documented == {f.name for f in fields(RegistrationInputs)}


def test_the_option_table_can_read_it_without_simpleitk():
    import subprocess
    import sys

    from tests.helpers.cli import ROOT, env

    code = "import sys, taoreg.imaging.inputs; print('SimpleITK' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env())
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr
