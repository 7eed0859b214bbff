"""The evidence report over the committed cells (benchmarks/results/evidence/<task>_<row>_seed<k>_cell.json).

Run directories (runs/evidence) do not outlive their machine, so a session that adds cells rebuilds the report
from every committed cell rather than from its own run directory: the cells are laid out as evidence.py's
`<out>/<task>/<row>/seed<k>/cell.json` in a scratch folder and `evidence.report` runs over it.

    python benchmarks/evidence_report.py            # writes benchmarks/results/evidence/report.json
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import evidence  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "evidence"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cells", type=Path, default=RESULTS, help="folder of <task>_<row>_seed<k>_cell.json files")
    p.add_argument("--out", type=Path, default=None, help="report.json to write (default: <cells>/report.json)")
    a = p.parse_args(argv)
    tasks = sorted(evidence.TASKS, key=len, reverse=True)  # reach_rand before reach, if both existed
    with tempfile.TemporaryDirectory() as tmp:
        for f in sorted(a.cells.glob("*_cell.json")):
            m = re.match(r"(.*)_seed(\d+)_cell\.json$", f.name)
            task = next((t for t in tasks if m and m.group(1).startswith(t + "_")), None)
            if task is None:
                raise SystemExit(f"{f.name}: not <task>_<row>_seed<k>_cell.json with a task from {list(evidence.TASKS)}")
            cell = Path(tmp) / task / m.group(1)[len(task) + 1:] / f"seed{m.group(2)}"
            cell.mkdir(parents=True)
            shutil.copy(f, cell / "cell.json")
        evidence.report(Path(tmp))
        shutil.copy(Path(tmp) / "report.json", a.out or a.cells / "report.json")


if __name__ == "__main__":
    main()
