"""benchmarks/camera_failure.py: the recipe's carried prior against its cold and donor prior and the better
ACT row, episode by episode over the shared evaluation seeds, pooled over training seeds."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import camera_failure  # noqa: E402


def _run(successes):
    return {"successes": successes, "n": len(successes), "pc_success": 100 * sum(successes) / len(successes)}


def _write(folder: Path, cell: dict):
    folder.mkdir(parents=True)
    (folder / "cell.json").write_text(json.dumps(cell))


def _recipe(root: Path, seed: int, carried, cold, donor):
    n = len(carried)
    _write(root / f"seed{seed}", {"eval_seed": 5000, "chance": 0.14, "evals": {
        "recurrent": _run([True] * n), "dropped_after_cue": _run(carried), "dropped_after_cue_cold": _run(cold),
        "dropped_after_cue_donor": _run(donor), "blind": _run([False] * n)}})


def _peer(root: Path, row: str, seed: int, carried, eval_seed: int = 5000):
    n = len(carried)
    _write(root / row / f"seed{seed}", {"eval_seed": eval_seed, "eval": {
        "trained": _run([True] * n), "dropped_after_cue": _run(carried), "blind": _run([False] * n)}})


def test_pairs_episode_by_episode_pooled_over_seeds_against_the_better_peer(tmp_path, capsys):
    t, f = True, False
    for s in (0, 1):
        _recipe(tmp_path / "recipe", s, [t, t, t, f], [f, f, t, f], [f, t, f, f])
        _peer(tmp_path / "peers", "act", s, [f, f, f, f])
        _peer(tmp_path / "peers", "act_blanked", s, [t, f, f, f])
    r = camera_failure.table(tmp_path / "recipe", tmp_path / "peers")
    assert r["seeds"] == [0, 1] and r["better_peer"] == "act_blanked"
    c = r["pooled_comparisons"]
    assert c["carried - cold"]["won"] == 4 and c["carried - cold"]["lost"] == 0
    assert c["carried - donor"]["won"] == 4 and c["carried - donor"]["lost"] == 0
    # Against act_blanked episode 0 ties (both succeed): 2 won per seed, none lost.
    assert c["carried - act_blanked (the better peer)"]["won"] == 4
    assert all("holm_p" in v for v in c.values())
    assert r["per_seed"][0]["recipe"]["carried"]["pc"] == 75.0
    camera_failure.print_table(r)
    assert "LeRobot act blanked" in capsys.readouterr().out


def test_refuses_runs_that_do_not_share_their_episodes(tmp_path):
    _recipe(tmp_path / "recipe", 0, [True, False], [False, False], [False, False])
    _peer(tmp_path / "peers", "act", 0, [False, False], eval_seed=6000)
    with pytest.raises(SystemExit, match="do not share"):
        camera_failure.table(tmp_path / "recipe", tmp_path / "peers")


def test_reads_cells_as_committed_under_results(tmp_path):
    _recipe(tmp_path / "runner", 1, [True, False], [False, False], [False, False])
    committed = tmp_path / "committed"
    committed.mkdir()
    (committed / "recipe_seed1_cell.json").write_text((tmp_path / "runner" / "seed1" / "cell.json").read_text())
    assert list(camera_failure.seeds_of(committed)) == [1]
    assert camera_failure.seeds_of(committed) == camera_failure.seeds_of(tmp_path / "runner")


def test_a_row_beside_is_shown_with_its_own_priors_and_compared_but_never_the_peer(tmp_path, capsys):
    t, f = True, False
    for s in (0, 1):
        _recipe(tmp_path / "recipe", s, [t, t, t, f], [f, f, t, f], [f, t, f, f])
        _peer(tmp_path / "peers", "act", s, [f, f, f, f])
        _peer(tmp_path / "beside", "full", s, [t, t, f, f])  # better than ACT, yet not a peer
        cell = json.loads((tmp_path / "beside" / "full" / f"seed{s}" / "cell.json").read_text())
        cell["eval"]["dropped_after_cue_cold"] = _run([f, t, f, f])
        (tmp_path / "beside" / "full" / f"seed{s}" / "cell.json").write_text(json.dumps(cell))
    r = camera_failure.table(tmp_path / "recipe", tmp_path / "peers", tmp_path / "beside")
    assert r["better_peer"] == "act" and r["beside_rows"] == ["full"]
    assert r["per_seed"][0]["full"]["cold"]["pc"] == 25.0 and "donor" not in r["per_seed"][0]["full"]
    c = r["pooled_comparisons"]
    assert c["carried - full"]["won"] == 2 and c["carried - full"]["lost"] == 0 and "holm_p" in c["carried - full"]
    camera_failure.print_table(r)
    assert "EvoScene full" in capsys.readouterr().out
