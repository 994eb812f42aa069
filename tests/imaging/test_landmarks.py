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


# --- the other formats: Slicer .fcsv and .mrk.json, elastix point files ----------------------

import json  # noqa: E402

import numpy as np  # noqa: E402

from taoreg.imaging.landmarks import landmark_format, write_landmarks, write_moved  # noqa: E402

FCSV = """# Markups fiducial file version = 4.11
# CoordinateSystem = {system}
# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID
vtkMRMLMarkupsFiducialNode_0,10.5,-20,30,0,0,0,1,1,1,0,apex,"base, left",vtkMRMLScalarVolumeNode1
vtkMRMLMarkupsFiducialNode_1,1,2,3,0,0,0,1,1,1,0,F-2,,
"""


@pytest.mark.parametrize("system, sign", [("RAS", -1), ("0", -1), ("LPS", 1), ("1", 1)])
def test_fcsv_in_either_coordinate_system(tmp_path, system, sign):
    path = tmp_path / "marks.fcsv"
    path.write_text(FCSV.format(system=system))
    p, extra = read_landmarks(str(path))
    np.testing.assert_array_equal(p, [[10.5 * sign, -20 * sign, 30], [1 * sign, 2 * sign, 3]])
    assert extra[0]["label"] == "apex" and extra[0]["desc"] == "base, left"
    assert extra[0]["id"] == "vtkMRMLMarkupsFiducialNode_0"
    # written back in LPS with every column, and read back the same
    write_landmarks(str(tmp_path / "out.fcsv"), p, extra=extra)
    assert "# CoordinateSystem = LPS" in (tmp_path / "out.fcsv").read_text()
    q, extra2 = read_landmarks(str(tmp_path / "out.fcsv"))
    np.testing.assert_array_equal(q, p)
    assert extra2 == extra


def test_fcsv_keeps_its_own_columns_and_quoted_newlines(tmp_path):
    (tmp_path / "a.fcsv").write_text('# CoordinateSystem = LPS\n# columns = id,x,y,z,label,note\n'
                                     '1,1,2,3,apex,"two\nlines"\n2,4,5,6,base,plain\n')
    p, extra = read_landmarks(str(tmp_path / "a.fcsv"))
    assert p.tolist() == [[1, 2, 3], [4, 5, 6]] and extra[0]["note"] == "two\nlines"
    write_landmarks(str(tmp_path / "b.fcsv"), p, extra=extra)
    q, extra2 = read_landmarks(str(tmp_path / "b.fcsv"))
    assert q.tolist() == p.tolist() and [e["note"] for e in extra2] == ["two\nlines", "plain"]


def test_fcsv_of_old_slicer_without_header_lines_is_ras(tmp_path):
    (tmp_path / "old.fcsv").write_text("F-1,1,2,3,0,0,0,1,1,1,0,F-1,,\n")
    p, extra = read_landmarks(str(tmp_path / "old.fcsv"))
    assert p.tolist() == [[-1, -2, 3]] and extra[0]["label"] == "F-1"


def test_mrk_json_round_trip_and_ras(tmp_path):
    doc = {"@schema": "x", "markups": [{"type": "Fiducial", "coordinateSystem": "RAS", "controlPoints": [
        {"id": "1", "label": "apex", "description": "d", "position": [1.0, 2.0, 3.0], "selected": True},
        {"id": "2", "label": "base", "position": [-4.0, 5.5, 6.0]}]}]}
    (tmp_path / "a.mrk.json").write_text(json.dumps(doc))
    p, extra = read_landmarks(str(tmp_path / "a.mrk.json"))
    assert p.tolist() == [[-1, -2, 3], [4, -5.5, 6]]
    assert extra[0] == {"id": "1", "label": "apex", "description": "d", "selected": True}
    # an orientation in RAS comes to LPS as Slicer writes it: its x and y rows negated
    doc["markups"][0]["controlPoints"][0]["orientation"] = [-1, 0, 0, 0, -1, 0, 0, 0, 1]
    (tmp_path / "o.mrk.json").write_text(json.dumps(doc))
    assert read_landmarks(str(tmp_path / "o.mrk.json"))[1][0]["orientation"] == [1, 0, 0, 0, 1, 0, 0, 0, 1]
    write_landmarks(str(tmp_path / "b.mrk.json"), p + 1, extra=extra)
    out = json.loads((tmp_path / "b.mrk.json").read_text())
    m = out["markups"][0]
    assert m["coordinateSystem"] == "LPS" and m["controlPoints"][0]["label"] == "apex"
    assert m["controlPoints"][0]["selected"] is True
    q, _ = read_landmarks(str(tmp_path / "b.mrk.json"))
    np.testing.assert_array_equal(q, p + 1)


def test_mrk_json_written_back_keeps_the_file_level_fields(tmp_path):
    """Issue 32: the moved points go back into the input's document, each markup with its own
    fields (name, display, locked, ...) and the points it held; only the positions (and the
    coordinate system: LPS) change."""
    display = {"color": [0.4, 1.0, 1.0], "glyphScale": 3.0}
    doc = {"@schema": "https://example/markups-schema-v1.0.0.json#", "markups": [
        {"type": "Fiducial", "name": "prostate", "coordinateSystem": "RAS", "locked": True, "labelFormat": "%N-%d",
         "controlPoints": [{"id": "1", "label": "apex", "position": [1.0, 2.0, 3.0]}], "display": display},
        {"type": "Fiducial", "name": "seeds", "coordinateUnits": "mm", "measurements": [],
         "controlPoints": [{"id": "1", "label": "s1", "position": [0.0, 0.0, 0.0]},
                           {"id": "2", "label": "s2", "position": [1.0, 1.0, 1.0]}]}]}
    (tmp_path / "a.mrk.json").write_text(json.dumps(doc))
    p, extra = read_landmarks(str(tmp_path / "a.mrk.json"))
    write_landmarks(str(tmp_path / "b.mrk.json"), p + 1, extra=extra)
    out = json.loads((tmp_path / "b.mrk.json").read_text())
    assert out["@schema"] == doc["@schema"] and [m["name"] for m in out["markups"]] == ["prostate", "seeds"]
    first, second = out["markups"]
    assert first["locked"] is True and first["labelFormat"] == "%N-%d" and first["display"] == display
    assert first["coordinateSystem"] == "LPS" and second["coordinateSystem"] == "LPS" and second["measurements"] == []
    assert [[c["label"] for c in m["controlPoints"]] for m in out["markups"]] == [["apex"], ["s1", "s2"]]
    np.testing.assert_array_equal(read_landmarks(str(tmp_path / "b.mrk.json"))[0], p + 1)


def test_csv_landmarks_in_ras_read_and_written_with_x_and_y_negated(tmp_path):
    """Issue 32: -taoreg_csv_coordinates RAS (RegistrationInputs.csv_coordinates, the one
    declaration of its default): the CSV files read, and landmarks.csv written, in RAS."""
    from taoreg.app.table import OPTIONS
    from taoreg.errors import InputError as Refused
    from taoreg.imaging.inputs import RegistrationInputs
    from taoreg.imaging.pipeline import landmark_pairs_input, landmarks_input, reference_landmarks_input

    assert OPTIONS["csv_coordinates"].default == RegistrationInputs("m", "r").csv_coordinates == "LPS"
    assert OPTIONS["csv_coordinates"].choices == ("LPS", "RAS")
    with pytest.raises(Refused, match="^csv_coordinates must be one of LPS, RAS, not 'ras'$"):
        RegistrationInputs("m", "r", csv_coordinates="ras")
    (tmp_path / "m.csv").write_text("name,x,y,z\na,1,2,3\nb,-4,5,6.5\n")
    (tmp_path / "r.csv").write_text("x,y,z\n1,2,4\n-4,5,7.5\n")
    lps = np.array([[-1.0, -2, 3], [4, -5, 6.5]])
    points, rows, fmt = landmarks_input(str(tmp_path / "m.csv"), "RAS")
    np.testing.assert_array_equal(points, lps)
    assert rows == [{"name": "a"}, {"name": "b"}] and fmt == "csv"
    np.testing.assert_array_equal(landmarks_input(str(tmp_path / "m.csv"))[0], -lps * [1, 1, -1])  # LPS: as written
    truth = reference_landmarks_input(str(tmp_path / "r.csv"), points, "RAS")
    np.testing.assert_array_equal(landmark_pairs_input((str(tmp_path / "m.csv"), str(tmp_path / "r.csv")), "RAS")[1],
                                  truth)
    # landmarks.csv in RAS: the moved and moving points and u with x and y negated; errors alike
    write_moved(str(tmp_path / "moved.csv"), points, points + [1, 0, 0], rows, [True, True], truth, system="RAS")
    back, cols = read_landmarks(str(tmp_path / "moved.csv"), "RAS")
    np.testing.assert_allclose(back, points + [1, 0, 0])
    assert [float(c["dx"]) for c in cols] == [-1.0, -1.0] and [float(c["moving_x"]) for c in cols] == [1.0, -4.0]
    assert [float(c["error_mm"]) for c in cols] == pytest.approx([np.sqrt(2), np.sqrt(2)])
    write_landmarks(str(tmp_path / "w.csv"), points, csv_system="RAS")
    np.testing.assert_array_equal(read_landmarks(str(tmp_path / "w.csv"), "RAS")[0], points)


def test_elastix_point_files(tmp_path):
    (tmp_path / "p.txt").write_text("point\n2\n1.5 2 3\n-4 5 6e1\n")
    p, extra = read_landmarks(str(tmp_path / "p.txt"))
    assert p.tolist() == [[1.5, 2, 3], [-4, 5, 60]] and extra == [{}, {}]
    write_landmarks(str(tmp_path / "q.pts"), p * 2)
    assert (tmp_path / "q.pts").read_text().splitlines()[:2] == ["point", "2"]
    q, _ = read_landmarks(str(tmp_path / "q.pts"))
    np.testing.assert_array_equal(q, p * 2)


@pytest.mark.parametrize("name, text, message", [
    ("a.txt", "index\n1\n1 2 3\n", "holds voxel indices"),
    ("a.txt", "point\n3\n1 2 3\n", "announces 3 points but holds 1"),
    ("a.txt", "point\n1\n1 2\n", "line 3: '1 2' is not three finite numbers"),
    ("a.txt", "1 2 3\n", "the first line must be .point."),
    ("a.fcsv", "# CoordinateSystem = IJK\nF,1,2,3,0,0,0,1,1,1,0,F,,\n", "line 1: coordinate system"),
    ("a.fcsv", "F,1,2,x,0,0,0,1,1,1,0,F,,\n", "line 1: position .* is not three"),
    ("a.fcsv", "# columns = id,x,y\nF,1,2\n", "has no column z"),
    ("a.fcsv", "# only comments\n", "holds no point"),
    ("a.mrk.json", '{"markups": [{"controlPoints": [{"label": "F-1", "positionStatus": "missing"}]}]}',
     "control point F-1 is not placed"),
    ("a.mrk.json", '{"markups": [{"controlPoints": [{"label": "F-2", "position": "", "positionStatus": "undefined"}]}]}',
     "control point F-2 is not placed .positionStatus undefined"),
    ("a.mrk.json", '{"markups": [{"controlPoints": [{"label": "F-3", "position": null}]}]}',
     "F-3: position None is not three numbers"),
    ("a.mrk.json", '{"markups": [{"controlPoints": [{"label": "F-4", "position": "123"}]}]}',
     "F-4: position '123' is not three numbers"),
    ("a.mrk.json", '{"markups": ["x"]}', "markup 1 is not a markup"),
    ("a.mrk.json", '{"markups": [{"controlPoints": {"a": 1}}]}', "'controlPoints' is not a list"),
    ("a.mrk.json", '{"markups": [{"controlPoints": [7]}]}', "control point 1 is not a JSON object"),
    ("a.mrk.json", "{not json", "not valid JSON"),
    ("a.mrk.json", '{"nodes": []}', "no 'markups' list"),
    ("a.xyz", "1 2 3\n", "unknown extension"),
])
def test_bad_landmark_files_of_every_format(tmp_path, name, text, message):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(InputError, match=f"landmark file .*{name}.*{message}"):
        read_landmarks(str(path))


def test_format_from_extension():
    assert [landmark_format(n) for n in ("a.CSV", "b.fcsv", "c.mrk.json", "d.txt", "e.pts")] == \
        ["csv", "fcsv", "mrk.json", "elastix", "elastix"]


def test_moved_table_keeps_the_columns_and_says_the_displacement(tmp_path):
    moving = np.array([[1.0, 2, 3], [4, 5, 6]])
    moved = moving + [[0.5, 0, -1], [0, 0, 0]]
    extra = [{"ID": "a7", "name": "apex", "x": "ignored"}, {"ID": "b", "name": "base"}]
    write_moved(str(tmp_path / "m.csv"), moving, moved, extra, [True, False])
    text = (tmp_path / "m.csv").read_text().splitlines()
    assert text[0] == "id,name,x,y,z,moving_x,moving_y,moving_z,dx,dy,dz,inside_mesh"
    assert text[1].startswith("a7,apex,1.5,2.0,2.0,1.0,2.0,3.0,0.5,0.0,-1.0,1")
    assert text[2].endswith(",0")
    p, rows = read_landmarks(str(tmp_path / "m.csv"))  # a landmark file of the moved points
    np.testing.assert_array_equal(p, moved)
    assert rows[1]["id"] == "b" and rows[1]["inside_mesh"] == "0"
