"""benchmarks/evidence_report.py: the report over committed cells lays them out as the runner's folders, so a
cell's task, row and seed come from its file name and its pairing with the baseline row survives."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import evidence_report  # noqa: E402

COMMITTED = Path(__file__).parents[1] / "benchmarks" / "results" / "evidence"
CELLS = ("occluded_reach_baseline_seed0_cell.json", "occluded_reach_lingbot_vla_seed0_cell.json",
         "remember_side_baseline_seed1_cell.json")


def test_the_report_reads_each_cell_under_its_task_row_and_seed(tmp_path):
    for name in CELLS:
        shutil.copy(COMMITTED / name, tmp_path / name)
    evidence_report.main(["--cells", str(tmp_path), "--out", str(tmp_path / "report.json")])
    rows = {(r["task"], r["row"], r["seed"]): r for r in json.loads((tmp_path / "report.json").read_text())["cells"]}
    assert set(rows) == {("occluded_reach", "baseline", 0), ("occluded_reach", "lingbot_vla", 0),
                         ("remember_side", "baseline", 1)}
    cells = {name: json.loads((COMMITTED / name).read_text()) for name in CELLS}
    lingbot, base = cells[CELLS[1]]["eval"]["trained"]["successes"], cells[CELLS[0]]["eval"]["trained"]["successes"]
    assert rows["occluded_reach", "lingbot_vla", 0]["success_pc"] == pytest.approx(100 * sum(lingbot) / len(lingbot))
    paired = rows["occluded_reach", "lingbot_vla", 0]["vs_baseline"]
    assert (paired["won"], paired["lost"]) == (sum(a and not b for a, b in zip(lingbot, base)),
                                               sum(b and not a for a, b in zip(lingbot, base)))
    assert "vs_baseline" not in rows["remember_side", "baseline", 1]  # a baseline pairs with no one


def test_a_file_not_named_as_a_cell_is_refused_by_name(tmp_path):
    shutil.copy(COMMITTED / CELLS[0], tmp_path / "occluded_reach_baseline_cell.json")  # no seed in the name
    with pytest.raises(SystemExit, match="occluded_reach_baseline_cell.json"):
        evidence_report.main(["--cells", str(tmp_path)])
