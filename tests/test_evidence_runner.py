"""benchmarks/evidence.py: rows are the paper's presets and LeRobot's peers, cells resume, reports pair episodes."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import evidence  # noqa: E402


def test_sign_test_is_exact_and_two_sided():
    assert evidence.sign_test_p(0, 0) == 1.0
    assert evidence.sign_test_p(5, 0) == pytest.approx(2 / 32)
    assert evidence.sign_test_p(3, 3) == 1.0
    assert evidence.sign_test_p(1, 9) == evidence.sign_test_p(9, 1) == pytest.approx(2 * 11 / 1024)


def test_the_one_sided_sign_test_finds_only_the_first_run_worse():
    from lerobot_evoscene.tools.success_stats import sign_test_p_worse

    assert sign_test_p_worse(0, 0) == 1.0
    assert sign_test_p_worse(0, 5) == pytest.approx(1 / 32)  # lost every differing episode
    assert sign_test_p_worse(5, 0) == 1.0  # won every one: no sign of being worse
    assert sign_test_p_worse(1, 9) == pytest.approx(evidence.sign_test_p(1, 9) / 2)


def test_wilson_bounds_print_as_whole_percents_rounded_once():
    # 42/50 has an exact lower bound of 71.49%; a bound kept at one decimal (71.5) would print as 72
    lo, hi = evidence.success_rate([True] * 42 + [False] * 8)["wilson_95_pc"]
    assert f"{lo:.0f}-{hi:.0f}" == "71-92"
    assert f"{evidence.success_rate([True] * 2 + [False] * 48)['wilson_95_pc'][1]:.0f}" == "13"


def test_rows_name_real_presets_and_the_prior_row_reuses_a_trained_one():
    for name, row in evidence.ROWS.items():
        assert (row.preset is not None) + (row.policy_type is not None) + (row.eval_of is not None) == 1, name
        if row.preset:
            assert (evidence.CONFIGS / row.preset).is_file(), name
        if row.eval_of:
            assert evidence.ROWS[row.eval_of].preset, name  # evaluates a checkpoint another row trains
    assert "--policy.pretrained_backbone_weights=null" in evidence.ROWS["act"].train_args  # nothing downloads
    assert "--policy.pretrained_backbone_weights=null" in evidence.ROWS["diffusion"].train_args


def test_the_blanked_act_row_blacks_out_about_half_the_views_through_lerobots_own_transforms():
    """The act_blanked row's flags parse through lerobot-train's config, and LeRobot's ImageTransforms built from
    them gives each frame either untouched or all zero, about half of each (the dataset reader calls it per
    camera and per sample)."""
    import draccus
    import torch
    from lerobot.configs.train import TrainPipelineConfig
    from lerobot.transforms.transforms import ImageTransforms

    row = evidence.ROWS["act_blanked"]
    assert set(evidence.ROWS["act"].train_args) < set(row.train_args)  # ACT as sized, plus the blanking
    cfg = draccus.parse(TrainPipelineConfig, args=["--policy.type=act", "--dataset.repo_id=local/x",
                                                   "--policy.push_to_hub=false", *row.train_args])
    transform = ImageTransforms(cfg.dataset.image_transforms)
    torch.manual_seed(0)
    frame = torch.rand(3, 16, 16) * 0.8 + 0.1
    outs = [transform(frame) for _ in range(400)]
    blank = sum(not o.any() for o in outs)
    assert all(not o.any() or torch.equal(o, frame) for o in outs)
    assert 160 < blank < 240, blank


def test_camera_failure_drops_every_view_after_the_cue_at_the_recordings_anti_aliasing(tmp_path):
    s = evidence.Settings(tmp_path, evals=("base", "camera_failure"), msaa_samples=0)
    conditions = s.conditions(evidence.ROWS["act_blanked"])
    assert set(conditions) == {"trained", "blind", "dropped_after_cue"}
    c = conditions["dropped_after_cue"]
    cmd = [str(x) for x in evidence.eval_command(s, evidence.TASKS["uncovered_reach"], tmp_path, tmp_path, c.dropout,
                                                 c.env_args)]
    assert "--env.events=drop_views@cue" in cmd and "--env.msaa_samples=0" in cmd and "--env.task=uncovered_reach" in cmd
    default = [str(x) for x in evidence.eval_command(evidence.Settings(tmp_path), evidence.TASKS["reach_rand"],
                                                     tmp_path, tmp_path, 0.0, ())]
    assert not any(a.startswith("--env.msaa_samples") for a in default)  # the suite's own default


def _run(successes: list[bool]) -> dict:
    return {"successes": successes, "n": len(successes), "pc_success": 100 * sum(successes) / len(successes)}


def _cell(out: Path, row: str, successes: list[bool], seed: int = 0, more: dict | None = None):
    folder = out / "reach_rand" / row / f"seed{seed}"
    folder.mkdir(parents=True)
    n = len(successes)
    (folder / "cell.json").write_text(json.dumps({
        "task": "reach_rand", "row": row, "seed": seed, "eval_seed": 5000, "chance": 0.0, "donor_view": "head",
        "train": {"train_wall_s": 60.0, "updt_s": 0.5, "params": 10},
        "eval": {"trained": _run(successes), "blind": _run([False] * n),
                 **{k: _run(v) for k, v in (more or {}).items()}}}))


def test_report_leaves_out_the_cells_of_a_removed_row_and_says_so(tmp_path, capsys):
    _cell(tmp_path, "baseline", [True, False])
    _cell(tmp_path, "a_removed_variant", [True, True])
    result = evidence.report(tmp_path)
    assert [r["row"] for r in result["cells"]] == ["baseline"]
    assert "no longer has: a_removed_variant" in capsys.readouterr().out


def test_report_flags_a_cell_trained_past_the_budget(tmp_path):
    _cell(tmp_path, "baseline", [True, False])
    slow = tmp_path / "reach_rand" / "baseline" / "seed0" / "cell.json"
    c = json.loads(slow.read_text())
    c["train"]["train_wall_s"] = 60 * (evidence.CELL_BUDGET_MIN + 1)
    slow.write_text(json.dumps(c))
    assert evidence.report(tmp_path)["cells"][0]["over_budget"]


def test_eval_sets_blank_views_as_named_and_the_donor_test_only_where_a_prior_is_carried():
    s = evidence.Settings(Path("x"), evals=("base", "camera_dropout", "donor"), donor_view="wrist")
    assert set(s.conditions(evidence.ROWS["baseline"])) == {"trained", "blind", *evidence.CAMERA_DROPOUT}
    prior = s.conditions(evidence.ROWS["prior"])
    assert {"donor", "own_view_replaced", "donor_view_replaced", "own_view_blanked"} <= set(prior)
    assert prior["dropout25"].dropout == 0.25 and prior["dropout50"].dropout == 0.5 and prior["blind"].dropout == 1
    # Blind from the step after the first re-observation: the frames of steps 0 and EXECUTED are seen.
    assert prior["blind_after_first"].env_args == (f"--env.events=drop_views@{evidence.EXECUTED + 1}",)
    assert prior["donor_view_replaced"].policy_args == ("--policy.inference.prior_source=donor", "--policy.inference.donor_view=wrist")
    assert prior["own_view_blanked"].env_args == ("--env.events=drop_view:wrist@0",)
    assert prior["own_view_blanked"].policy_args == () and "--policy.inference.prior_source=donor" not in str(prior["trained"])
    for own, donor in evidence.DONOR_PAIRS.values():  # each pair differs in the prior's source alone
        assert prior[own].env_args == prior[donor].env_args and prior[own].dropout == prior[donor].dropout
        assert set(prior[donor].policy_args) - set(prior[own].policy_args) == {"--policy.inference.prior_source=donor"}


def test_report_tables_camera_dropout_against_the_baseline_and_own_against_donor_prior(tmp_path):
    drop = {"dropout25": [True, True, False, False], "dropout50": [True, False, False, False],
            "blind_after_first": [False] * 4}
    _cell(tmp_path, "baseline", [True, True, True, False], more=drop)
    _cell(tmp_path, "prior", [True, True, True, True], more={
        **drop, "blind_after_first": [True, True, False, False], "donor": [False, True, True, True],
        "own_view_replaced": [True, True, True, False], "donor_view_replaced": [False, False, False, True]})
    by_row = {c["row"]: c for c in evidence.report(tmp_path)["cells"]}
    d = by_row["prior"]["camera_dropout"]
    assert d["dropout25"]["pc"] == 50.0 and d["blind_after_first"]["pc"] == 50.0
    assert d["blind_after_first"]["vs_baseline"] == {"diff_pc": 50.0, "won": 2, "lost": 0, "sign_test_p": 0.5}
    assert "vs_baseline" not in by_row["baseline"]["camera_dropout"]["dropout25"]
    donor = by_row["prior"]["donor"]
    assert donor["all views"]["own_vs_donor"]["won"] == 1 and donor["all views"]["own_vs_donor"]["lost"] == 0
    # The donor table's two comparisons are one family: all views p=1.0 keeps 1.0, view replaced 0.625 -> 1.0.
    assert donor["view replaced"]["own_vs_donor"] == {"diff_pc": 50.0, "won": 3, "lost": 1, "sign_test_p": 0.625,
                                                      "holm_p": 1.0}
    assert "view blanked" not in donor and "donor" not in by_row["baseline"]


def test_report_totals_the_raw_training_times_not_the_rounded_minutes(tmp_path):
    for row in ("baseline", "geo"):
        _cell(tmp_path, row, [True, False])
        f = tmp_path / "reach_rand" / row / "seed0" / "cell.json"
        c = json.loads(f.read_text())
        c["train"]["train_wall_s"] = 20.0  # 0.3 min each when rounded; 0.7 min together
        f.write_text(json.dumps(c))
    r = evidence.report(tmp_path)
    assert [c["train_min"] for c in r["cells"]] == [0.3, 0.3] and r["total_train_min"] == 0.7


def test_report_pairs_each_row_with_the_baseline_on_the_same_episodes(tmp_path):
    _cell(tmp_path, "baseline", [True, False, False, True])
    _cell(tmp_path, "geo", [True, True, True, False])
    _cell(tmp_path, "prior", [True, True, True, True])
    r = evidence.report(tmp_path)
    by_row = {c["row"]: c for c in r["cells"]}
    assert "vs_baseline" not in by_row["baseline"]
    assert by_row["geo"]["vs_baseline"] == {"diff_pc": 25.0, "won": 2, "lost": 1, "sign_test_p": 1.0, "holm_p": 1.0}
    assert by_row["prior"]["vs_baseline"]["won"] == 2 and by_row["prior"]["vs_baseline"]["lost"] == 0
    # The prior row is also paired with the row whose checkpoint it evaluates (geo), condition by condition.
    assert by_row["prior"]["vs_checkpoint_row"]["row"] == "geo"
    assert by_row["prior"]["vs_checkpoint_row"]["trained"] == {"diff_pc": 25.0, "won": 1, "lost": 0,
                                                               "sign_test_p": 1.0, "holm_p": 1.0}
    assert "vs_checkpoint_row" not in by_row["geo"]
    assert r["total_train_min"] == 2.0  # the prior row trains nothing
    assert not any(c["over_budget"] for c in r["cells"])
    assert json.loads((tmp_path / "report.json").read_text()) == r


@pytest.mark.slow
def test_one_tiny_cell_end_to_end_through_lerobot_train_and_eval(tmp_path):
    out = tmp_path / "evidence"
    args = ["--out", str(out), "--tasks", "reach_rand", "--rows", "baseline,act", "--seeds", "0", "--episodes", "2",
            "--steps", "2", "--batch-size", "2", "--eval-episodes", "2"]
    evidence.main(args)
    for row in ("baseline", "act"):
        cell = json.loads((out / "reach_rand" / row / "seed0" / "cell.json").read_text())
        assert cell["eval"]["trained"]["n"] == cell["eval"]["blind"]["n"] == 2
        assert cell["train"]["command"].startswith("lerobot-train ") and cell["train"]["params"] > 0
        assert cell["chance"] == 0.0
        blind_log = (out / "reach_rand" / row / "seed0" / "eval_blind.log").read_text().splitlines()[0]
        assert "lerobot-eval" in blind_log and "--env.view_dropout=1.0" in blind_log
    act = json.loads((out / "reach_rand" / "act" / "seed0" / "cell.json").read_text())
    assert "--policy.type=act" in act["train"]["command"]
    report = json.loads((out / "report.json").read_text())
    assert {c["row"] for c in report["cells"]} == {"baseline", "act"}
    assert "vs_baseline" in next(c for c in report["cells"] if c["row"] == "act")
    mtime = (out / "reach_rand" / "act" / "seed0" / "cell.json").stat().st_mtime
    evidence.main(args)  # resumes: every cell is done, nothing runs again
    assert (out / "reach_rand" / "act" / "seed0" / "cell.json").stat().st_mtime == mtime
    # A later eval set runs on the trained checkpoint: no training again, the cell gains the evaluations.
    trained = (out / "reach_rand" / "act" / "seed0" / "train.json").stat().st_mtime
    evidence.main([*args[:4], "--rows", "act", *args[6:], "--evals", "camera_dropout"])
    assert (out / "reach_rand" / "act" / "seed0" / "train.json").stat().st_mtime == trained
    act = json.loads((out / "reach_rand" / "act" / "seed0" / "cell.json").read_text())
    assert set(act["eval"]) == {"trained", "blind", *evidence.CAMERA_DROPOUT}
    after_first = (out / "reach_rand" / "act" / "seed0" / "eval_blind_after_first.log").read_text().splitlines()[0]
    assert f"--env.events=drop_views@{evidence.EXECUTED + 1}" in after_first


def test_a_cell_records_the_budget_its_checkpoint_was_trained_with():
    """A cell evaluated again from a kept training folder reports the steps and batch size of its training
    command, not the flags of the run that evaluated it; without a command, the flags."""
    s = evidence.Settings(Path("x"), steps=1500, batch_size=8)
    info = {"command": "lerobot-train --steps=400 --batch_size=4 --policy.memory.scene_noise_scale=0.0 --seed=0"}
    assert evidence.trained_budget(info, s) == (400, 4)
    assert evidence.trained_budget({}, s) == (1500, 8)


def test_a_paired_difference_prints_a_p_below_its_precision_as_a_bound():
    d = {"diff_pc": 40.0, "won": 20, "lost": 0, "sign_test_p": 0.000002}
    assert evidence.paired_text(d) == "+40 pts (20/0, p<0.01)"
    assert evidence.paired_text(d, digits=3) == "+40 pts (20/0, p<0.001)"
    assert evidence.paired_text({**d, "sign_test_p": 0.3438}) == "+40 pts (20/0, p=0.34)"


def test_holm_correction_steps_down_and_stays_monotone():
    from lerobot_evoscene.tools.success_stats import holm_adjust

    # Sorted: 0.005 x4 = 0.02, 0.01 x3 = 0.03, 0.03 x2 = 0.06, 0.04 x1 = 0.04 -> 0.06 (never below a smaller p's).
    assert holm_adjust([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm_adjust([0.5, 0.9]) == [1.0, 1.0] and holm_adjust([]) == []


def test_every_table_of_paired_comparisons_prints_holm_corrected_p(tmp_path, capsys):
    _cell(tmp_path, "baseline", [False] * 20)
    _cell(tmp_path, "geo", [True] * 12 + [False] * 8)
    _cell(tmp_path, "act", [True] * 3 + [False] * 17)
    by_row = {c["row"]: c for c in evidence.report(tmp_path)["cells"]}
    geo, act = by_row["geo"]["vs_baseline"], by_row["act"]["vs_baseline"]
    # A family of two: the smaller p doubles, the larger stays (it is not below the first's correction).
    assert geo["holm_p"] == pytest.approx(min(1.0, 2 * geo["sign_test_p"]), abs=1e-4)
    assert act["holm_p"] == pytest.approx(max(act["sign_test_p"], geo["holm_p"]), abs=1e-4)
    out = capsys.readouterr().out
    assert "vs baseline (won/lost, p, Holm)" in out and "+60 pts (12/0, p<0.01, Holm<0.01)" in out


def test_the_training_curve_is_read_from_the_log_by_window_count():
    from train_log import losses

    lines = [f"INFO ot_train.py:641 step:{s} smpl:8 ep:1 epch:0.1 loss:{v} grdn:1.0 lr:1e-4 updt_s:0.5 data_s:0.0"
             for s, v in (("975", 0.5), ("1K", 0.4), ("1K", 0.3))]
    assert losses("\n".join(["noise", *lines]), 25) == {25: 0.5, 50: 0.4, 75: 0.3}
    diffusion = evidence.ROWS["diffusion"].train_args
    assert "--policy.drop_n_last_frames=0" in diffusion and "--policy.n_obs_steps=2" in diffusion


def test_the_views_lost_recipe_trains_on_from_its_ceiling_and_its_flags_parse_into_a_valid_config(tmp_path):
    """The recipe row starts from its ceiling row's checkpoint (`--policy.path`) with its own steps; the two stages'
    flags are accepted by lerobot-train's config parser and the policy's own checks (bptt, lost-view recall)."""
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    recipe, ceiling = evidence.ROWS["views_lost"], evidence.ROWS["views_lost_ceiling"]
    assert recipe.init_of == "views_lost_ceiling" and ceiling.preset and recipe.carries_prior
    s = evidence.Settings(tmp_path, steps=3000)
    init = tmp_path / "ceiling" / "pretrained_model"
    args = [str(a) for a in evidence.train_args(s, recipe, tmp_path, "reach_rand", 0, tmp_path / "t", init)]
    assert f"--policy.path={init}" in args and "--steps=400" in args and "--save_freq=400" in args
    assert "--steps=3000" in [str(a) for a in evidence.train_args(s, ceiling, tmp_path, "reach_rand", 0, tmp_path)]
    for row in (ceiling, recipe):
        a = [x for x in evidence.train_args(s, row, tmp_path, "reach_rand", 0, tmp_path / "t")]
        keep = [str(x) for x in a if not str(x).startswith(("--config_path", "--output_dir"))]
        policy = draccus.parse(TrainPipelineConfig, config_path=str(evidence.CONFIGS / row.preset), args=keep).policy
        policy.__post_init__()
    assert policy.train_prior_mode == "bptt" and policy.memory.train_views_lost == 1.0
    assert policy.memory.one_step_write_back and policy.memory.hold_prior_when_blind and policy.loss_hooks == []


def test_views_lost_runs_the_cold_and_donor_prior_only_where_a_prior_is_carried():
    s = evidence.Settings(Path("x"), evals=("base", "views_lost"))
    assert set(s.conditions(evidence.ROWS["act_blanked"])) == {"trained", "blind", "dropout50", "blind_after_first",
                                                                   "own_view_blanked"}
    carried = s.conditions(evidence.ROWS["views_lost"])
    for name in ("trained", "dropout50", "blind_after_first", "own_view_blanked"):
        for source, arg in evidence.PRIOR_SOURCES.items():
            other = carried[f"{name}_{source}"]  # the same views lost; only the prior's source differs
            assert other.dropout == carried[name].dropout and other.env_args == carried[name].env_args
            assert set(other.policy_args) - set(carried[name].policy_args) == {arg}
    assert "blind_cold" not in carried  # the base set has no prior variants
    assert set(evidence.every_condition("head")) >= set(carried)


def test_report_counts_the_stage_a_cell_started_from_and_pairs_carried_with_cold_and_donor(tmp_path):
    _cell(tmp_path, "views_lost", [True, True, True, True], more={
        "blind_after_first": [True, True, True, False], "blind_after_first_cold": [False, False, True, False],
        "blind_after_first_donor": [False, True, False, False]})
    f = tmp_path / "reach_rand" / "views_lost" / "seed0" / "cell.json"
    c = json.loads(f.read_text())
    c.update(init_of="views_lost_ceiling", init_train={"train_wall_s": 60 * evidence.CELL_BUDGET_MIN})
    f.write_text(json.dumps(c))
    r = evidence.report(tmp_path)["cells"][0]
    assert r["train_min"] == evidence.CELL_BUDGET_MIN + 1 and r["over_budget"]
    after = r["prior_sources"]["blind_after_first"]
    assert after["recurrent"]["pc"] == 75.0 and after["cold"]["pc"] == 25.0 and after["donor"]["pc"] == 25.0
    assert after["vs_cold"]["won"] == 2 and after["vs_cold"]["lost"] == 0
    assert after["vs_donor"]["won"] == 2 and after["vs_donor"]["lost"] == 0
    assert after["vs_cold"]["holm_p"] == after["vs_donor"]["holm_p"] == 1.0  # one family of two, p=0.5 each
    assert "trained" not in r["prior_sources"]  # run with the carried prior only


def test_report_sets_the_recipe_against_the_better_peer_on_each_condition_pooled_over_seeds(tmp_path, capsys):
    t, f = True, False
    for seed in (0, 1):
        _cell(tmp_path, "views_lost", [t, t, f, f], seed, more={"blind_after_first": [t, t, t, f]})
        _cell(tmp_path, "act", [t, t, t, f], seed, more={"blind_after_first": [f, f, f, f]})
        _cell(tmp_path, "act_blanked", [t, f, f, f], seed, more={"blind_after_first": [t, f, f, f]})
    peers = {d["condition"]: d for d in evidence.report(tmp_path)["recipe_against_peers"]}
    assert peers["trained"]["peer"] == "act" and peers["blind_after_first"]["peer"] == "act_blanked"
    assert peers["trained"]["seeds"] == [0, 1] and peers["trained"]["recipe"]["n"] == 8
    assert (peers["trained"]["won"], peers["trained"]["lost"]) == (0, 2)
    assert peers["trained"]["worse_p"] == 0.25 and "holm_p" in peers["trained"]
    assert (peers["blind_after_first"]["won"], peers["blind_after_first"]["lost"]) == (4, 0)
    assert "recipe - peer" in capsys.readouterr().out
