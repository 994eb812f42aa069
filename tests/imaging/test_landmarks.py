"""Landmark files: a header naming x, y, z; every malformed file refused with its line."""
import pytest

from taoreg.errors import InputError
from taoreg.imaging.landmarks import read_landmarks


@pytest.mark.parametrize("text, message", [
    ("", "is empty"),
    ("\n\n", "is empty"),
    ("x,y,z\n", "has a header but no landmarks"),
    ("1,2,3\n4,5,6\n", "the first line must be a header naming the columns x,y,z"),
    ("x,y,name\n1,2,a\n", "the header has no column z"),
    ("x,y,z,X\n1,2,3,4\n", "column 'x' appears more than once"),
    ("x,y,z\n1,2,3\n4,five,6\n", "line 3: y value 'five' is not a number"),
    ("x,y,z\n1,2,nan\n", "line 2: z value 'nan' is not finite"),
    ("x,y,z\n1,2,3\n\n1,2\n", "line 4: 2 fields, but the header has 3"),
])
def test_read_landmarks_bad_inputs(tmp_path, text, message):
    path = tmp_path / "marks.csv"
    path.write_text(text)
    with pytest.raises(InputError, match="landmark file .*marks.csv.*" + message):
        read_landmarks(str(path))


def test_read_landmarks_missing_or_binary(tmp_path):
    with pytest.raises(InputError, match="landmark file .*none.csv does not exist"):
        read_landmarks(str(tmp_path / "none.csv"))
    (tmp_path / "bin.csv").write_bytes(bytes([0xFF, 0xFE, 0x00, 0x81]) * 10)
    with pytest.raises(InputError, match="bin.csv is not a text CSV file"):
        read_landmarks(str(tmp_path / "bin.csv"))
