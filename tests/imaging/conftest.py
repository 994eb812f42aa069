"""The small phantom of the end-to-end tests, made once for the files that register it."""
import pytest

from tests.helpers.once import made_once
from tests.helpers.phantoms import make_small_phantom


@pytest.fixture(scope="session")
def phantom(tmp_path_factory):
    return made_once(tmp_path_factory, "phantom", make_small_phantom)
