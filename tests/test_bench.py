"""``herdflow bench``'s table formatter (no benchmark runs here: see the per-subsystem tests)."""

from __future__ import annotations

from herdflow.bench import MISSING, format_tables


def test_format_tables_gives_each_list_its_own_columns_and_keeps_every_figure():
    results = {
        # Rows of one list with different keys, as the field list has (build rows, one optimisation row).
        "field": [
            {"what": "field build", "grid": "100x100", "build_ms": 12.34},
            {"what": "optimisation", "values": 141, "seconds": 98.76},
        ],
        "env": [
            {"env": "single", "agent_steps_per_s": 1234.5, "ratio": 0.75},
            {"env": "vectorised", "agent_steps_per_s": 2345.6, "ratio": 0.79},
        ],
        "empty": [],
    }
    text = format_tables(results)
    blocks = text.split("\n\n")
    assert [block.splitlines()[0] for block in blocks] == ["[field]", "[env]"]  # empty lists are left out

    field_lines = blocks[0].splitlines()
    # The union of the rows' keys, in first-seen order.
    assert field_lines[1].split() == ["what", "grid", "build_ms", "values", "seconds"]
    build, optimisation = (line.split() for line in field_lines[2:])
    assert build == ["field", "build", "100x100", "12.34", MISSING, MISSING]
    assert optimisation == ["optimisation", MISSING, MISSING, "141", "98.76"]
    # Columns line up: every line of a table is as wide as its header (cells right-aligned).
    widths = {len(line) for line in field_lines[2:]}
    assert len(widths) == 1

    env_lines = blocks[1].splitlines()
    assert env_lines[1].split() == ["env", "agent_steps_per_s", "ratio"]
    # Small figures keep their digits (0.75 and 0.79 are not both 0.8).
    assert env_lines[2].split() == ["single", "1,234.5", "0.75"]
    assert env_lines[3].split() == ["vectorised", "2,345.6", "0.79"]


def test_format_tables_float_cells():
    text = format_tables({"x": [{"rate": 123456.78, "ms": 3.0, "gb": 1.4125, "ratio": 0.75, "n": 7}]})
    assert text.splitlines()[2].split() == ["123,456.8", "3.0", "1.413", "0.75", "7"]
