"""taoreg.compare.table: the tables, compare.csv and compare.png of rows scored on the tiny
phantom case (conftest's case)."""
import os

from taoreg import compare


def test_tables_csv_and_plot(tmp_path, case):
    from taoreg.compare import baselines

    rows = []
    for seed in (1, 2):
        for method, field in (("identity", baselines.identity(case["reference_image"])[0]),
                              ("taoreg", case["true_field"])):
            m = compare.evaluate(field, case)
            m.update(case=seed, method=method, seconds=1.0)
            rows.append(m)
    text = compare.write_outputs(str(tmp_path), rows, ["identity", "taoreg"], [1, 2])
    assert "| all | average |" in text and "**0.00**" in text
    assert {"compare.csv", "compare.md", "compare.png"} <= set(os.listdir(tmp_path))
    lines = (tmp_path / "compare.csv").read_text().splitlines()
    assert len(lines) == 1 + 2 * 2 * 5  # header + cases x methods x landmarks
