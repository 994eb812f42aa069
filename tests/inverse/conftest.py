"""The phantom case of the registration tests, made once for the files that register it."""
import json

import pytest

from tests.helpers.cases import P, make_case
from tests.helpers.once import made_once


def _make(folder):
    args = make_case(str(folder), 4.0, 6.0, {P.BLADDER: 20.0, P.RECTUM: 15.0})
    (folder / "args.json").write_text(json.dumps(args))


@pytest.fixture(scope="session")
def case(tmp_path_factory):
    """The command line's inputs of a phantom case: reference surfaces from a 4 mm truth mesh,
    the moving mesh at 6 mm (no inverse crime)."""
    folder = made_once(tmp_path_factory, "registration-case", _make)
    return json.loads((folder / "args.json").read_text())
