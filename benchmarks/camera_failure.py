"""The camera-failure table (issue 44): the recipe's checkpoint with the carried, the cold and a donor's prior,
against LeRobot's ACT rows, every view lost from the step the cue ends, on the same evaluation episodes.

    python benchmarks/camera_failure.py --recipe benchmarks/results/views_lost/variant8 \
        --peers benchmarks/results/views_lost/camera_failure/peers \
        --out benchmarks/results/views_lost/camera_failure/table.json

`--recipe` holds the memory runner's cells (`seed<k>/cell.json`, benchmarks/memory.py, or as committed,
`*seed<k>_cell.json`), `--peers` the evidence
runner's (`<row>/seed<k>/cell.json`, benchmarks/evidence.py, `--evals camera_failure`). Both runners evaluate the
same seeds, so episode i is the same scene in every run and the comparisons pair episode by episode, pooled over
the training seeds. The better peer is the one with the higher pooled rate. `--beside` holds more evidence-runner
rows of EvoScene (the paper recipe, `full`): shown with their own carried, cold and donor prior where they carry
one, and compared with the recipe, but never the peer. The table's comparisons are one Holm family.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evidence import better_of, holm_family, paired_difference, paired_text, rate_text, success_rate  # noqa: E402

from lerobot_evoscene.tools.result_file import write_json  # noqa: E402

# The recipe's evaluations (memory runner names) and the peers' (evidence runner names).
RECIPE = {"views kept": "recurrent", "carried": "dropped_after_cue", "cold": "dropped_after_cue_cold",
          "donor": "dropped_after_cue_donor", "every view dropped": "blind"}
PEER = {"views kept": "trained", "carried": "dropped_after_cue", "every view dropped": "blind"}
BESIDE = {**PEER, "cold": "dropped_after_cue_cold", "donor": "dropped_after_cue_donor"}


def seeds_of(folder: Path) -> dict[int, dict]:
    """A runner's cells by training seed: `seed<k>/cell.json` as the runners write them, or `*seed<k>_cell.json`
    as they are committed under benchmarks/results/."""
    cells = {int(f.parent.name.removeprefix("seed")): f for f in folder.glob("seed*/cell.json")}
    cells.update({int(f.name.rsplit("seed", 1)[1].removesuffix("_cell.json")): f for f in folder.glob("*seed*_cell.json")})
    return {s: json.loads(f.read_text()) for s, f in sorted(cells.items())}


def evaluations(cell: dict) -> dict:
    """A cell's runs by name: the memory runner keeps them under "evals", the evidence runner under "eval"."""
    return cell.get("evals") or cell["eval"]


def successes(cell: dict, name: str) -> list[bool]:
    return evaluations(cell)[name]["successes"]


def row_folders(folder: Path | None) -> dict[str, dict[int, dict]]:
    if folder is None:
        return {}
    return {p.name: seeds_of(p) for p in sorted(folder.iterdir()) if p.is_dir() and seeds_of(p)}


def table(recipe: Path, peers: Path, beside: Path | None = None) -> dict:
    ours = seeds_of(recipe)
    rows, others = row_folders(peers), row_folders(beside)
    everyone = (*rows.values(), *others.values())
    seeds = sorted(s for s in ours if all(s in r for r in everyone))
    if not seeds or not rows:
        raise SystemExit(f"no training seed has both a recipe cell under {recipe} and every peer's under {peers}")
    for s in seeds:
        n = {len(successes(ours[s], RECIPE["carried"]))} | {len(successes(r[s], PEER["carried"])) for r in everyone}
        if len(n) > 1 or any(ours[s]["eval_seed"] != r[s]["eval_seed"] for r in everyone):
            raise SystemExit(f"seed {s}: the runs do not share their evaluation episodes ({n} episodes)")
    per_seed = {}
    for s in seeds:
        per_seed[s] = {"recipe": {k: success_rate(successes(ours[s], v)) for k, v in RECIPE.items()},
                       **{row: {k: success_rate(successes(r[s], v)) for k, v in PEER.items()} for row, r in rows.items()},
                       **{row: {k: success_rate(successes(r[s], v)) for k, v in BESIDE.items()
                                if v in evaluations(r[s])} for row, r in others.items()}}
        per_seed[s]["chance_pc"] = round(100 * ours[s]["chance"], 1)

    def pooled(cells: dict[int, dict], name: str, over: list[int]) -> list[bool]:
        return [x for s in over for x in successes(cells[s], name)]

    peer_runs = {row: pooled(r, PEER["carried"], seeds) for row, r in rows.items()}
    better = better_of(peer_runs)
    against = {"cold": (ours, RECIPE["cold"]), "donor": (ours, RECIPE["donor"]), better: (rows[better], PEER["carried"]),
               **{row: (r, BESIDE["carried"]) for row, r in others.items()}}

    def compare(over: list[int], better_label: str) -> dict:
        carried = pooled(ours, RECIPE["carried"], over)
        return {f"carried - {k}{better_label if k == better else ''}": paired_difference(carried, pooled(c, name, over))
                for k, (c, name) in against.items()}

    comparisons = compare(seeds, " (the better peer)")
    holm_family(list(comparisons.values()))
    per_seed_vs = {s: compare([s], "") for s in seeds}
    peer_rates = {row: success_rate(run) for row, run in peer_runs.items()}
    return {"recipe": str(recipe), "peers": str(peers), **({"beside": str(beside)} if beside else {}), "seeds": seeds, "per_seed": per_seed,
            "per_seed_comparisons": per_seed_vs, "pooled_peer_rates": peer_rates, "better_peer": better,
            "pooled_comparisons": comparisons, "beside_rows": sorted(others)}


def print_table(t: dict) -> None:
    print("| row | seed | views kept | views lost after the cue: carried prior | cold prior | donor prior "
          "| every view dropped | chance |")
    print("|---|---|---|---|---|---|---|---|")
    for s in t["seeds"]:
        cell = t["per_seed"][s]
        for row, r in cell.items():
            if row == "chance_pc":
                continue
            name = "recipe" if row == "recipe" else (f"EvoScene {row}" if row in t["beside_rows"]
                                                     else f"LeRobot {row.replace('_', ' ')}")
            print(f"| {name} | {s} | {rate_text(r['views kept'])} | {rate_text(r['carried'])} | "
                  f"{rate_text(r['cold']) if 'cold' in r else '-'} | {rate_text(r['donor']) if 'donor' in r else '-'} | "
                  f"{rate_text(r['every view dropped'])} | {cell['chance_pc']:.0f}% |")
    print("\nper seed:")
    for s, d in t["per_seed_comparisons"].items():
        print(f"  seed {s}: " + ", ".join(f"{k} {paired_text(v)}" for k, v in d.items()))
    print("\npooled over both seeds (one Holm family):")
    for k, v in t["pooled_comparisons"].items():
        print(f"  {k}: {paired_text(v, digits=3)}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--recipe", type=Path, required=True, help="the memory runner's cell folder of the recipe")
    p.add_argument("--peers", type=Path, required=True, help="the evidence runner's task folder of the peer rows")
    p.add_argument("--beside", type=Path, default=None,
                   help="the evidence runner's task folder of more EvoScene rows to show and compare (not peers)")
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    t = table(a.recipe, a.peers, a.beside)
    print_table(t)
    if a.out:
        write_json(a.out, {"command": " ".join(["benchmarks/camera_failure.py", *(argv or sys.argv[1:])]), **t})


if __name__ == "__main__":
    main()
