"""benchmarks/memory.py: modes differ only in the training prior, every checkpoint is evaluated four ways on the
same episodes, the report pairs recurrent against cold prior; one tiny BPTT cell runs through LeRobot's scripts."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
import memory  # noqa: E402


def test_modes_differ_only_in_the_training_prior_and_the_ceiling_keeps_the_cue():
    for name, mode in memory.MODES.items():
        assert all(a.startswith("--policy.train_prior_mode=") or a.startswith("--policy.memory.bptt_")
                   for a in mode.train_args), name
    assert memory.MODES["cue_visible"].cue_visible and not memory.MODES["bptt"].cue_visible
    assert memory.EVALS["blind"][0] == 1.0 and "--env.events=drop_views@cue" in memory.EVALS["dropped_after_cue"][1]
    assert "--policy.inference.prior_source=donor" in memory.EVALS["donor_prior"][1]


def test_the_ceilings_schedule_keeps_each_memory_tasks_cue_in_view_and_names_its_objects():
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv

    assert memory.cue_visible_events("remember_side") == "show:cue@cue"
    assert memory.cue_visible_events("occluded_reach") == "hide:occluder@cue"
    assert memory.cue_visible_events("uncovered_reach") == ""
    for task in ("remember_side", "occluded_reach", "remember_color"):  # a schedule the env accepts
        EvoSceneFetchEnv(task, resolution=16, events=memory.cue_visible_events(task)).close()


def test_the_spanning_unroll_reaches_from_the_last_cue_call_to_the_latest_decision():
    """remember_side Rand: calls every 4 steps; the cue is last seen by the call at cue_steps - 4 and the decision
    call is at cue_steps + delay_steps, so the longest delay (4 periods) needs 6 calls in one unroll."""
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv

    span = memory.decision_span("remember_side")
    assert span == 6
    env = EvoSceneFetchEnv("remember_side", resolution=16, randomized=True)
    longest = 0
    for seed in range(60):
        env.reset(seed=seed)
        t = env.task_obj
        p = t.period
        longest = max(longest, (t.decision_step - (t.cue_steps - p)) // p + 1)
    env.close()
    assert longest == span


def _cell(out: Path, mode: str, recurrent: list[bool], cold: list[bool], more: dict | None = None):
    folder = out / "remember_side" / mode / "seed0"
    folder.mkdir(parents=True)
    n = len(recurrent)

    def ev(s):
        return {"successes": s, "n": n, "pc_success": 100 * sum(s) / n, "args": []}

    (folder / "cell.json").write_text(json.dumps({
        "task": "remember_side", "mode": mode, "seed": 0, "steps": 10, "chance": 0.5, "eval_seed": 5000,
        "train": {"train_wall_s": 120.0, "updt_s": 0.5}, "donor_view": "external" if more else None,
        "evals": {"recurrent": ev(recurrent), "cold_prior": ev(cold), "dropped_after_cue": ev(cold),
                  "blind": ev([False] * n), "donor_prior": ev(recurrent),
                  **{k: ev(v) for k, v in (more or {}).items()}}}))


def test_the_donor_view_conditions_are_the_evidence_runners_and_change_one_camera():
    assert memory.evals_for(None) is memory.EVALS
    e = memory.evals_for("external")
    assert set(e) - set(memory.EVALS) == {k for pair in memory.DONOR_VIEW_PAIRS for k in pair}
    assert e["own_view_replaced"] == (0.0, ("--policy.inference.donor_view=external",))
    assert e["donor_view_replaced"] == (0.0, ("--policy.inference.prior_source=donor", "--policy.inference.donor_view=external"))
    assert e["donor_view_blanked"] == (0.0, ("--policy.inference.prior_source=donor", "--env.events=drop_view:external@0"))


def test_report_pairs_own_and_donor_prior_under_a_replaced_view(tmp_path):
    _cell(tmp_path, "bptt_span", [True] * 4, [False] * 4, more={
        "own_view_replaced": [True, True, False, False], "donor_view_replaced": [False, False, False, True]})
    (c,) = memory.report(tmp_path)["cells"]
    assert c["own_view_replaced_vs_donor_view_replaced"] == {"diff_pc": 25.0, "won": 2, "lost": 1,
                                                             "sign_test_p": 1.0, "holm_p": 1.0}
    assert c["donor_view"] == "external" and "own_view_blanked_vs_donor_view_blanked" not in c


def test_report_pairs_recurrent_with_cold_prior_on_the_same_episodes(tmp_path):
    _cell(tmp_path, "bptt", [True, True, True, False], [True, False, False, True])
    r = memory.report(tmp_path)
    (c,) = r["cells"]
    assert c["recurrent"]["pc"] == 75.0 and c["cold_prior"]["pc"] == 50.0 and c["chance_pc"] == 50.0
    # The main table's comparisons are one family (Holm): both p=1.0 stay 1.0.
    assert c["recurrent_vs_cold_prior"] == {"diff_pc": 25.0, "won": 2, "lost": 1, "sign_test_p": 1.0, "holm_p": 1.0}
    assert c["recurrent_vs_donor_prior"] == {"diff_pc": 0.0, "won": 0, "lost": 0, "sign_test_p": 1.0, "holm_p": 1.0}
    # The cue of each episode is replayed from its seed: every episode is counted under its own cue.
    assert sum(int(v.split("/")[1]) for v in c["recurrent_by_cue"].values()) == 4
    assert sum(int(v.split("/")[0]) for v in c["recurrent_by_cue"].values()) == 3
    lo, hi = c["recurrent"]["wilson_95_pc"]
    assert lo < 75.0 < hi and r["total_train_min"] == 2.0


def test_the_camera_failure_table_pairs_the_carried_prior_with_cold_and_donor_under_lost_views(tmp_path, capsys):
    cold = memory.EVALS["dropped_after_cue_cold"][1]
    donor = memory.EVALS["dropped_after_cue_donor"][1]
    assert "--env.events=drop_views@cue" in cold and "--policy.prior_mode=cold" in cold
    assert "--env.events=drop_views@cue" in donor and "--policy.inference.prior_source=donor" in donor
    _cell(tmp_path, "bptt_span", [True] * 4, [False] * 4, more={
        "dropped_after_cue": [True, True, True, False], "dropped_after_cue_cold": [False, False, True, False],
        "dropped_after_cue_donor": [True, True, False, True]})
    (c,) = memory.report(tmp_path)["cells"]
    # Its own Holm family, the table's two comparisons: p = 0.5 doubled.
    assert c["dropped_after_cue_vs_dropped_after_cue_cold"] == {"diff_pc": 50.0, "won": 2, "lost": 0,
                                                                "sign_test_p": 0.5, "holm_p": 1.0}
    assert c["dropped_after_cue_vs_dropped_after_cue_donor"] == {"diff_pc": 0.0, "won": 1, "lost": 1,
                                                                 "sign_test_p": 1.0, "holm_p": 1.0}
    assert "| views kept | views lost after the cue: carried prior |" in capsys.readouterr().out


def test_report_names_a_sign_test_below_its_printed_precision(tmp_path, capsys):
    _cell(tmp_path, "bptt", [True] * 20, [False] * 20)
    r = memory.report(tmp_path)
    assert r["cells"][0]["recurrent_vs_cold_prior"]["sign_test_p"] < 1e-5
    assert "+100 pts (20/0, p<0.001, Holm<0.001)" in capsys.readouterr().out


@pytest.mark.slow
def test_one_tiny_bptt_cell_through_lerobot_train_and_eval(tmp_path):
    out = tmp_path / "memory"
    args = ["--out", str(out), "--task", "remember_side", "--modes", "bptt", "--episodes", "2", "--steps", "2",
            "--batch-size", "2", "--eval-episodes", "2"]
    memory.main(args)
    folder = out / "remember_side" / "bptt" / "seed0"
    cell = json.loads((folder / "cell.json").read_text())
    assert set(cell["evals"]) == set(memory.EVALS) and all(e["n"] == 2 for e in cell["evals"].values())
    assert "--policy.train_prior_mode=bptt" in cell["train"]["command"] and cell["chance"] == 0.5
    # The unroll's store travels with the training checkpoint.
    assert (folder / "train" / "checkpoints" / "last" / "pretrained_model" / "scene_prior_store.safetensors").is_file()
    assert "--env.events=drop_views@cue" in (folder / "eval_dropped_after_cue.log").read_text().splitlines()[0]
    mtime = (folder / "cell.json").stat().st_mtime
    memory.main(args)  # resumes: nothing runs again
    assert (folder / "cell.json").stat().st_mtime == mtime

    # A curriculum cell starts from that checkpoint's weights, named after both modes.
    # An --eval-arg reaches every evaluation and is kept in the cell.
    memory.main([*args[:4], "--modes", "cold", "--init-from", "bptt", *args[6:],
                 "--eval-arg=--policy.inference.action_noise_scale=0", "--evals", "blind"])
    curriculum = out / "remember_side" / "cold_from_bptt" / "seed0"
    cell = json.loads((curriculum / "cell.json").read_text())
    assert cell["init_from"] == "bptt" and f"--policy.path={folder / 'train' / 'checkpoints' / 'last' / 'pretrained_model'}" \
        in cell["train"]["command"]
    assert "--policy.train_prior_mode=cold" in cell["train"]["command"]
    assert cell["eval_args"] == ["--policy.inference.action_noise_scale=0"]
    # --evals runs only those (and recurrent, which every cell reports).
    assert set(cell["evals"]) == {"recurrent", "blind"}
    assert all("--policy.inference.action_noise_scale=0" in (curriculum / f"eval_{name}.log").read_text().splitlines()[0]
               for name in cell["evals"])

    # Where each episode went: the candidate the arm came closest to after the decision, beside success.
    from memory_outcomes import outcomes

    result = outcomes(folder / "train" / "checkpoints" / "last" / "pretrained_model", "remember_side", 2, 5000,
                      policy_args={"prior_mode": "cold"})
    assert result["success"]["n"] == 2 and result["policy_args"] == {"prior_mode": "cold"}
    for ep in result["episodes"]:
        assert ep["answer"] in ("left", "right") and ep["went_for"] in (*ep["closest_m"], "none")
        if ep["went_for"] != "none":
            assert ep["went_for"] == min(ep["closest_m"], key=ep["closest_m"].get)
    counts = [result[k]["k"] for k in ("went_for_answer", "went_for_a_wrong_candidate", "went_for_none")]
    assert sum(counts) == 2

    # What the carried scene holds of the cue at three calls: held-out accuracy of a probe on frozen states.
    from cue_probe import CALLS, cue_probe

    probe = cue_probe(folder / "train" / "checkpoints" / "last" / "pretrained_model", "remember_side", 10, 5000,
                      policy_args={"memory.scene_noise_scale": "0"})
    assert probe["policy_args"] == {"memory.scene_noise_scale": "0", "prior_mode": "recurrent"}
    assert probe["episodes"] == 10 and 50.0 <= probe["majority_answer_pc"] <= 100.0
    assert set(probe["held_out_episodes"]) == set(probe["held_out_pc"]) == set(probe["subset_majority_answer_pc"])
    # The first delay and decision calls always have a carried prior; a one-period cue's last call does not.
    assert {f"{c}.{s}" for c in CALLS[1:] for s in ("prior", "s_p")} <= set(probe["held_out_pc"])
    assert all(0.0 <= v <= 100.0 for v in probe["held_out_pc"].values())
    # Remember_side Rand's delay is 2-4 periods: the later delay calls are the 2nd to the 4th.
    later = {k.split(".")[0] for k in probe["held_out_episodes"]} - set(CALLS)
    assert later <= {"delay_call_2", "delay_call_3", "delay_call_4"}


def test_init_from_needs_that_checkpoint(tmp_path):
    with pytest.raises(SystemExit, match="run that mode first"):
        memory.main(["--out", str(tmp_path), "--modes", "bptt", "--init-from", "cue_visible", "--data", str(tmp_path)])


def test_policy_args_are_read_as_their_fields_types():
    from memory_replay import _cast_like, policy_overrides

    args = policy_overrides(["scene_noise_scale=0", "prior_mode=cold", "donor_view=", "num_inference_steps=4"])
    assert args == {"scene_noise_scale": "0", "prior_mode": "cold", "donor_view": "", "num_inference_steps": "4"}
    assert _cast_like(1.0, "0") == 0.0 and isinstance(_cast_like(1.0, "0"), float)
    assert _cast_like(10, "4") == 4 and _cast_like("recurrent", "cold") == "cold"
    assert _cast_like(True, "false") is False and _cast_like(False, "1") is True
    with pytest.raises(SystemExit, match="not a bool"):
        _cast_like(True, "maybe")
    with pytest.raises(SystemExit, match="'0.5' is not of the field's type, int"):
        _cast_like(10, "0.5")
    with pytest.raises(SystemExit, match="FIELD=VALUE"):
        policy_overrides(["scene_noise_scale"])
