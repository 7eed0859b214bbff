"""Does the carried scene prior remember? Training prior modes compared on the suite's memory tasks.

    python benchmarks/memory.py --out runs/memory --task remember_side --modes cold,stored,bptt --steps 1500
    python benchmarks/memory.py --out runs/memory --report

Each mode trains EvoScene full (`policy_configs/ablation_full.json`: rep, pred, geo, recurrent prior at
inference; 16-step chunks, 4 actions per call) with LeRobot's `lerobot-train` on one Rand recording of the task
and the same step budget, differing only in `train_prior_mode` (cold, warm, stored, bptt: see
configuration_evoscene.py). Every checkpoint then runs `lerobot-eval` once per evaluation, on the same seeds:

  - recurrent:          as deployed, the written-back prior carried from call to call;
  - cold_prior:         `--policy.prior_mode=cold`: every call starts from the first-chunk prior (no memory);
  - dropped_after_cue:  recurrent, with every view black from the step the cue goes out (`drop_views@cue`);
  - dropped_after_cue_cold, dropped_after_cue_donor: the same camera failure from the cold and from a donor's
                        prior (on uncovered_reach, the camera-failure test);
  - blind:              every view dropped at every step (`--env.view_dropout=1.0`);
  - donor_prior:        recurrent, but each episode's chunks start from another episode's carried prior at the
                        same step (the paper's donor-prior test, lerobot_evoscene/prior_donor.py);
  - with `--donor-view V`, own and donor prior again with camera V's frame replaced by another episode's
    (own_view_replaced, donor_view_replaced) and with V blanked (own_view_blanked, donor_view_blanked).

The `cue_visible` mode is the learned ceiling: its own recording and every evaluation keep the cue in view
(the task's `cue_visible_events`: `show:cue@cue`; on occluded_reach `hide:occluder@cue`, the cover unseen), so
the task needs no memory. A cell (`<out>/<task>/<mode>/seed<k>/cell.json`) that exists is
kept and a trained checkpoint is not trained again, so a stopped run resumes. `--report` writes
`<out>/report.json` and a table with 95% Wilson intervals, chance, and recurrent against cold prior paired over
the same episodes (sign test).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import evidence  # noqa: E402  the evidence runner's train, evaluate and statistics parts

from lerobot_evoscene.tools.lerobot_scripts import SCRIPT_ENV, run_side_by_side, run_timed  # noqa: E402
from lerobot_evoscene.tools.result_file import write_json  # noqa: E402

PRESET = "ablation_full.json"


def cue_visible_events(task: str) -> str:
    """The `--env.events` schedule that keeps the task's cue in view ("" on a task that never hides it)."""
    from lerobot_evoscene.envs.tasks import make_task

    return make_task(task).cue_visible_events


@dataclass(frozen=True)
class Mode:
    train_args: tuple[str, ...]
    cue_visible: bool = False
    note: str = ""
    spans_task: bool = False  # BPTT unrolls the task's longest cue-to-decision run of calls (decision_span)


def decision_span(task: str) -> int:
    """Control calls from the last one that sees the cue to the decision, in the task's longest timeline: that
    call, one per delay period, and the decision call. A BPTT unroll shorter than this never has a decision's
    action loss reach a prefix that saw the cue (remember_side Rand: 6 calls; bptt_chunks is 3 by default)."""
    from lerobot_evoscene.envs.tasks import make_task

    return make_task(task).delay_periods.longest + 2


MODES: dict[str, Mode] = {
    "cold": Mode(("--policy.train_prior_mode=cold",), note="the paper's default: learned first-chunk prior"),
    "warm": Mode(("--policy.train_prior_mode=warm",), note="the deployed path on frame t-P, no gradient"),
    "stored": Mode(("--policy.train_prior_mode=stored",), note="the previous pass's hand-on, no gradient"),
    "bptt": Mode(("--policy.train_prior_mode=bptt", "--policy.memory.bptt_chunks=3"),
                 note="3 calls unrolled, gradient through a one-step write-back"),
    "bptt_span": Mode(("--policy.train_prior_mode=bptt",), spans_task=True,
                      note="the task's cue-to-decision span of calls unrolled (decision_span), one-step write-back"),
    "cue_visible": Mode(("--policy.train_prior_mode=cold",), cue_visible=True,
                        note="learned ceiling: the cue never goes out, in the data and in every evaluation"),
}

# name -> (view dropout, extra lerobot-eval arguments)
EVALS: dict[str, tuple[float, tuple[str, ...]]] = {
    "recurrent": (0.0, ()),
    "cold_prior": (0.0, ("--policy.prior_mode=cold",)),
    "dropped_after_cue": (0.0, ("--env.events=drop_views@cue",)),
    "blind": (1.0, ()),
    "donor_prior": (0.0, ("--policy.inference.prior_source=donor",)),
    # The cameras fail from the cue's end: the cold and the donor prior against the carried one, same episodes.
    "dropped_after_cue_cold": (0.0, ("--env.events=drop_views@cue", "--policy.prior_mode=cold")),
    "dropped_after_cue_donor": (0.0, ("--env.events=drop_views@cue", "--policy.inference.prior_source=donor")),
}
# Paired over the same episodes in the report: (name, against)
PAIRS = (("recurrent", "cold_prior"), ("recurrent", "donor_prior"))
# The camera-failure table's pairs: the carried prior against the cold and a donor's, every view lost after the cue.
CAMERA_FAILURE_PAIRS = (("dropped_after_cue", "dropped_after_cue_cold"), ("dropped_after_cue", "dropped_after_cue_donor"))
# The donor test with one view replaced by another episode's frame, or blanked (`--donor-view`): own against
# donor prior under each, as in the evidence runner (its all-views pair is recurrent against donor_prior here).
DONOR_VIEW_PAIRS = tuple(pair for name, pair in evidence.DONOR_PAIRS.items() if name != "all views")


def evals_for(donor_view: str | None) -> dict[str, tuple[float, tuple[str, ...]]]:
    """EVALS, plus the donor test's view conditions on `donor_view` when a camera is named."""
    if not donor_view:
        return EVALS
    views = {k: c for k, c in evidence.eval_sets(donor_view)["donor"].items() if k != "donor"}
    return {**EVALS, **{k: (c.dropout, (*c.policy_args, *c.env_args)) for k, c in views.items()}}


def record(out: Path, task: str, episodes: int, msaa: int, cue_visible: bool, privileged: bool) -> Path:
    name = task + ("_cue_visible" if cue_visible else "") + ("_privileged" if privileged else "")
    root = out / "data" / name
    if not (root / "meta" / "info.json").is_file():
        root.parent.mkdir(parents=True, exist_ok=True)
        shown = cue_visible_events(task) if cue_visible else ""
        events = [f"--events={shown}"] if shown else []
        events += ["--privileged-teacher"] if privileged else []
        run_timed([sys.executable, "-m", "lerobot_evoscene.data.record_suite", f"--root={root}",
                   f"--repo-id=local/{task}", f"--task={task}", f"--episodes={episodes}", "--randomized",
                   f"--msaa-samples={msaa}", "--overwrite", *events], root.parent / f"{root.name}.log")
    return root


def checkpoint_of(out: Path, task: str, mode_name: str, seed: int) -> Path:
    return out / task / mode_name / f"seed{seed}" / "train" / "checkpoints" / "last" / "pretrained_model"


def run_cell(s: evidence.Settings, task: str, mode_name: str, seed: int, data: Path | None, msaa: int,
             privileged: bool = False, init_from: str | None = None, donor_view: str | None = None,
             eval_args: tuple[str, ...] = (), only_evals: tuple[str, ...] = ()) -> dict:
    from lerobot_evoscene.envs.tasks import make_task

    mode = MODES[mode_name]
    train_args = mode.train_args + ((f"--policy.memory.bptt_chunks={decision_span(task)}",) if mode.spans_task else ())
    cell_name = mode_name
    if init_from:
        # A curriculum: this mode's training starts from another mode's trained weights (same task and seed),
        # with a fresh optimizer; the cell is named after both.
        init = checkpoint_of(s.out, task, init_from, seed)
        if not (init / "model.safetensors").is_file():
            raise SystemExit(f"--init-from {init_from}: no checkpoint at {init}; run that mode first.")
        train_args = (f"--policy.path={init}", *train_args)
        cell_name = f"{mode_name}_from_{init_from}"
    folder = s.out / task / cell_name / f"seed{seed}"
    result_file = folder / "cell.json"
    done = json.loads(result_file.read_text()) if result_file.is_file() else None
    if done is not None:  # an earlier run's donor view stays in the cell; one cell, one view
        before = done.get("donor_view")
        if before and donor_view and before != donor_view:
            raise SystemExit(f"{result_file} holds the donor test on the {before!r} view; evaluate "
                             f"--donor-view={donor_view} into another --out.")
        donor_view = donor_view or before
    wanted = evals_for(donor_view)
    if only_evals:  # "recurrent" always runs: every cell reports it
        wanted = {k: v for k, v in wanted.items() if k in ("recurrent", *only_evals)}
    if done is not None and set(done["evals"]) >= set(wanted):
        print(f"[{task} / {mode_name} / seed {seed}] done before, kept", flush=True)
        return done
    print(f"[{task} / {mode_name} / seed {seed}] {mode.note}", flush=True)
    folder.mkdir(parents=True, exist_ok=True)
    if mode.cue_visible or data is None:
        data = record(s.out, task, s.episodes, msaa, mode.cue_visible, privileged)
    train_info = evidence.train_once(s, evidence.Row(preset=PRESET, train_args=train_args), data, task, seed,
                                     folder / "train")
    ckpt = checkpoint_of(s.out, task, cell_name, seed)
    cell = evidence.Cell(task, True)
    always = (f"--env.msaa_samples={msaa}", *eval_args)
    todo = {}
    for name, (dropout, extra) in wanted.items():
        if (folder / f"eval_{name}" / "eval_info.json").is_file():
            continue
        if mode.cue_visible:  # the ceiling keeps the cue in view in every evaluation too
            events = [a.split("=", 1)[1] for a in extra if a.startswith("--env.events=")]
            events = [e for e in (cue_visible_events(task), *events) if e]
            extra = (*[a for a in extra if not a.startswith("--env.events=")],
                     *(["--env.events=" + ";".join(events)] if events else []))
        todo[name] = (evidence.eval_command(s, cell, ckpt, folder / f"eval_{name}", dropout, (*always, *extra)),
                      folder / f"eval_{name}.log")
    if todo:
        run_side_by_side(todo, env=SCRIPT_ENV)
    evals = {name: evidence.read_successes(folder / f"eval_{name}") for name in wanted}
    steps, batch_size = evidence.trained_budget(train_info, s)
    result = {"task": task, "mode": cell_name, "mode_note": mode.note + (f"; starts from the {init_from} "
                                                                         "checkpoint" if init_from else ""),
              "init_from": init_from, "train_args": list(train_args),
              "seed": seed, "steps": steps, "batch_size": batch_size, "data": str(data),
              "eval_seed": s.eval_seed, "msaa_samples": msaa, "privileged_teacher": privileged, "chance": make_task(task).chance, "train": train_info,
              "donor_view": donor_view, "eval_args": list(eval_args),
              "evals": {k: {**v, "args": list(wanted[k][1])} for k, v in evals.items()}}
    write_json(result_file, result)
    print("  " + "  ".join(f"{k} {v['pc_success']:.0f}%" for k, v in evals.items())
          + f"  ({evals['recurrent']['n']} episodes; training {train_info['train_wall_s'] / 60:.1f} min)", flush=True)
    return result


def success_by_cue(task: str, successes: list[bool], eval_seed: int) -> dict[str, str] | None:
    """Successes per cue value ("k/n"), the cue replayed from each episode's seed (lerobot-eval seeds episode i
    with eval_seed + i); a policy that ignores the cue succeeds on one value only."""
    from lerobot_evoscene.envs.suite_env import EvoSceneFetchEnv

    env = EvoSceneFetchEnv(task, resolution=16, randomized=True)
    counts: dict[str, list[int]] = {}
    for i, ok in enumerate(successes):
        env.reset(seed=eval_seed + i)
        if not hasattr(env.task_obj, "cue"):  # occluded_reach: a position, not a cue value
            env.close()
            return None
        k, n = counts.setdefault(env.task_obj.cue, [0, 0])
        counts[env.task_obj.cue] = [k + int(ok), n + 1]
    env.close()
    return {cue: f"{k}/{n}" for cue, (k, n) in sorted(counts.items())}


def report(out: Path) -> dict:
    cells = [json.loads(f.read_text()) for f in sorted(out.glob("*/*/seed*/cell.json"))]
    rows = []
    for c in cells:
        entry = {"task": c["task"], "mode": c["mode"], "seed": c["seed"], "steps": c["steps"],
                 "donor_view": c.get("donor_view"),
                 "chance_pc": round(100 * c["chance"], 1), "train_min": round(c["train"]["train_wall_s"] / 60, 1),
                 "updt_s": c["train"]["updt_s"]}
        for name, e in c["evals"].items():
            entry[name] = evidence.success_rate(e["successes"])
        entry["recurrent_by_cue"] = success_by_cue(c["task"], c["evals"]["recurrent"]["successes"], c["eval_seed"])
        for name, other in PAIRS + DONOR_VIEW_PAIRS + CAMERA_FAILURE_PAIRS:
            if name not in c["evals"] or other not in c["evals"]:
                continue
            entry[f"{name}_vs_{other}"] = evidence.paired_difference(c["evals"][name]["successes"],
                                                                     c["evals"][other]["successes"])
        rows.append(entry)
    # One family of comparisons per printed table: the main table's two columns, the donor-view table.
    evidence.holm_family([r[f"{n}_vs_{o}"] for r in rows for n, o in PAIRS if f"{n}_vs_{o}" in r])
    evidence.holm_family([r[f"{n}_vs_{o}"] for r in rows for n, o in DONOR_VIEW_PAIRS if f"{n}_vs_{o}" in r])
    evidence.holm_family([r[f"{n}_vs_{o}"] for r in rows for n, o in CAMERA_FAILURE_PAIRS if f"{n}_vs_{o}" in r])
    result = {"cells": rows, "total_train_min": evidence.total_train_min(cells)}
    write_json(out / "report.json", result)

    def pc(rate):
        return evidence.rate_text(rate) if rate else "-"

    def vs(r, key):
        d = r.get(key)
        return evidence.paired_text(d, digits=3) if d else "-"

    print("| task | training prior | seed | steps | recurrent | cold prior | views dropped after cue | all views "
          "dropped | donor prior | recurrent - cold (won/lost, p, Holm) | recurrent - donor | chance | training | step |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        step = f"{r['updt_s']:.2f} s" if r["updt_s"] else "-"
        print(f"| {r['task']} | {r['mode']} | {r['seed']} | {r['steps']} | {pc(r['recurrent'])} | "
              f"{pc(r.get('cold_prior'))} | {pc(r.get('dropped_after_cue'))} | {pc(r.get('blind'))} | "
              f"{pc(r.get('donor_prior'))} | "
              f"{vs(r, 'recurrent_vs_cold_prior')} | {vs(r, 'recurrent_vs_donor_prior')} | {r['chance_pc']:.0f}% | "
              f"{r['train_min']:.1f} min | {step} |")
    for r in rows:
        if r["recurrent_by_cue"]:
            print(f"{r['task']} / {r['mode']} / seed {r['seed']}: recurrent successes by cue "
                  + ", ".join(f"{k} {v}" for k, v in r["recurrent_by_cue"].items()))
    failures = [r for r in rows if any(f"{own}_vs_{other}" in r for own, other in CAMERA_FAILURE_PAIRS)]
    if failures:
        print("\n| task | training prior | seed | views kept | views lost after the cue: carried prior | cold prior "
              "| donor prior | carried - cold (won/lost, p, Holm) | carried - donor | every view dropped | chance |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for r in failures:
            print(f"| {r['task']} | {r['mode']} | {r['seed']} | {pc(r['recurrent'])} | {pc(r.get('dropped_after_cue'))} "
                  f"| {pc(r.get('dropped_after_cue_cold'))} | {pc(r.get('dropped_after_cue_donor'))} | "
                  f"{vs(r, 'dropped_after_cue_vs_dropped_after_cue_cold')} | "
                  f"{vs(r, 'dropped_after_cue_vs_dropped_after_cue_donor')} | {pc(r.get('blind'))} | "
                  f"{r['chance_pc']:.0f}% |")
    donors = [r for r in rows if any(f"{own}_vs_{other}" in r for own, other in DONOR_VIEW_PAIRS)]
    if donors:
        print("\n| task | training prior | seed | donor view | own prior, view replaced | donor prior, view replaced "
              "| own - donor | own prior, view blanked | donor prior, view blanked | own - donor |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for r in donors:
            cols = [f"{pc(r[own])} | {pc(r[other])} | {vs(r, f'{own}_vs_{other}')}" if own in r else "- | - | -"
                    for own, other in DONOR_VIEW_PAIRS]
            print(f"| {r['task']} | {r['mode']} | {r['seed']} | {r['donor_view']} | " + " | ".join(cols) + " |")
    print(f"total training: {result['total_train_min']:.1f} min")
    return result


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--task", default="remember_side", help="a memory task: remember_side, occluded_reach, "
                                                             "remember_color")
    p.add_argument("--modes", default="cold,stored,bptt", help=f"comma-separated, from {list(MODES)}")
    p.add_argument("--seeds", default="0")
    p.add_argument("--data", type=Path, default=None,
                   help="an existing Rand recording of the task (teacher data included); default: record one")
    p.add_argument("--episodes", type=int, default=200, help="demonstrations to record when --data is not given")
    p.add_argument("--msaa-samples", type=int, default=0, help="render anti-aliasing, recording and evaluation")
    p.add_argument("--privileged-teacher", action="store_true",
                   help="record with the simulator's full-scene teacher depth (occluders removed, remember_side's named pad "
                        "raised from the first step; beyond the paper)")
    p.add_argument("--init-from", default=None, choices=list(MODES),
                   help="start each mode's training from this mode's checkpoint of the same task and seed (a "
                        "curriculum, e.g. cue_visible); the cells are named <mode>_from_<init>")
    p.add_argument("--donor-view", default=None, help="also run the donor test with this camera's frame replaced "
                   "by another episode's, and blanked (own and donor prior each)")
    p.add_argument("--evals", default="", help=f"comma-separated evaluations to run, from {list(EVALS)} (and the "
                   "donor test's view conditions); default all. recurrent always runs")
    p.add_argument("--eval-arg", action="append", default=[],
                   help="extra lerobot-eval argument for every evaluation (e.g. --policy.inference.action_noise_scale=0); "
                        "a cell already evaluated keeps its evaluations, so give another --out")
    evidence.add_budget_args(p, steps=1500)
    a = p.parse_args(argv)
    out = a.out.resolve()
    if a.report:
        report(out)
        return
    modes = evidence.parse_list(a.modes, MODES, "modes")
    s = evidence.Settings(out, a.episodes, a.steps, a.batch_size, a.eval_episodes, a.eval_seed, a.train_arg)
    out.mkdir(parents=True, exist_ok=True)
    for seed in (int(x) for x in a.seeds.split(",")):
        for mode in modes:
            run_cell(s, a.task, mode, seed, a.data.resolve() if a.data else None, a.msaa_samples,
                     a.privileged_teacher, a.init_from, a.donor_view, tuple(a.eval_arg),
                     tuple(evidence.parse_list(a.evals, evals_for("head"), "evals")) if a.evals else ())
    report(out)


if __name__ == "__main__":
    main()
