"""What each part of EvoScene buys, against LeRobot's ACT and Diffusion Policy: one cell per (task, row, seed).

    python benchmarks/evidence.py --out runs/evidence --tasks reach_rand,push_clean,remember_side \
        --rows lingbot_vla,baseline,rep_pred,geo,prior,act,diffusion --seeds 0,1 \
        --episodes 400 --steps 3000 --eval-episodes 50
    python benchmarks/evidence.py --out runs/evidence --tasks reach_rand --rows baseline,prior \
        --seeds 0 --evals camera_dropout,donor    # more evaluations of cells already trained
    python benchmarks/evidence.py --out runs/evidence --report        # tables from the cells written so far

Every cell trains with LeRobot's own `lerobot-train` on the same recording of its task (recorded once per
task, teacher data included) and step budget, then runs `lerobot-eval` twice side by side on the same
evaluation seeds: as trained and with every view dropped (`--env.view_dropout=1.0`). It writes
`<out>/<task>/<row>/seed<k>/cell.json`; a cell whose JSON exists is skipped and a trained checkpoint is not
trained again, so a stopped run resumes cell by cell. `--report` writes `<out>/report.json` with Wilson
intervals, the chance level and paired differences against the baseline row on the same episodes.

`--evals` adds evaluation sets to every cell (`eval_sets`), run on the checkpoints already trained:
`camera_dropout` (each view blanked per env step at 25 and 50%; every view blanked after the first
re-observation), `donor` (the paper's own-versus-donor prior test, on rows that carry the prior) and
`camera_failure` (memory tasks: every view black from the step the cue ends, `--env.events=drop_views@cue`)
and `views_lost` (all views, 50% per view and step, every view after the first re-observation, the donor view
lost from the start). On rows
that carry the prior, `camera_failure` and `views_lost` also run each condition with the cold and a donor's
prior on the same episodes.

Rows (ROWS below): the paper's ladder from the ablation presets, `prior` (the `geo` checkpoint evaluated with the
recurrent prior on, never trained again), the views-lost recipe (`views_lost`, trained on from its
`views_lost_ceiling` stage, whose time counts in its budget), and LeRobot's ACT and Diffusion Policy from
scratch (no download: `pretrained_backbone_weights=null`), sized for this CPU; each cell records its measured
step time.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from train_log import LOG  # noqa: E402
from train_log import losses as train_losses  # noqa: E402

from lerobot_evoscene.tools.lerobot_scripts import BIN, SCRIPT_ENV, run_side_by_side, run_timed, suite_eval_command  # noqa: E402,E501
from lerobot_evoscene.tools.result_file import write_json  # noqa: E402
from lerobot_evoscene.tools.success_stats import holm_adjust, sign_test_p, sign_test_p_worse  # noqa: E402

CONFIGS = REPO / "policy_configs"
CHUNK, EXECUTED = 16, 4  # every row: 16-step chunks, 4 executed per call (episodes are 17-60 steps)


@dataclass(frozen=True)
class Row:
    """How a row's checkpoint is made (`preset` or `policy_type`) or reused (`eval_of`), and evaluated."""

    preset: str | None = None  # an EvoScene preset under policy_configs/
    policy_type: str | None = None  # a LeRobot policy, built from its own defaults plus `train_args`
    train_args: tuple[str, ...] = ()
    eval_of: str | None = None  # evaluate this row's checkpoint instead of training
    init_of: str | None = None  # train on from this row's checkpoint (trained first, not evaluated)
    steps: int | None = None  # this row's own lerobot-train steps; the runner's --steps otherwise
    eval_args: tuple[str, ...] = ()
    carries_prior: bool = False  # evaluated with the recurrent prior on, so the donor test applies
    note: str = ""


# LeRobot's ACT at its cost floor on this CPU (benchmarks/peer_sizing.py), no download; the ACT rows share it.
ACT_ARGS = ("--policy.pretrained_backbone_weights=null", f"--policy.chunk_size={CHUNK}",
            f"--policy.n_action_steps={EXECUTED}", "--policy.dim_model=128", "--policy.n_heads=4",
            "--policy.dim_feedforward=512", "--policy.n_encoder_layers=1", "--policy.n_vae_encoder_layers=1")
# The unrolled stage of the views-lost recipe (without its ceiling's flags, which it inherits by --policy.path).
VIEWS_LOST_UNROLL = (
    "--policy.train_prior_mode=bptt", "--policy.memory.bptt_chunks=3", "--policy.scratch.keypoint_presence=true",
    "--policy.memory.scene_noise_scale=0.0", "--policy.loss_hooks=[]", "--policy.memory.prior_carry=gated",
    "--policy.memory.scene_to_state=true", "--policy.memory.scene_to_keypoints=true",
    "--policy.memory.lost_view_recall_weight=1.0", "--policy.memory.hold_prior_when_blind=true",
    "--policy.memory.train_views_lost=1.0", "--policy.memory.one_step_write_back=true")
# The camera-failure test unrolls uncovered_reach's cue-to-decision span of 6 calls (benchmarks/memory.py's
# bptt_span); the views_lost row, on reach, 3.
CAMERA_FAILURE_SPAN = 6


def views_lost_unroll(calls: int) -> tuple[str, ...]:
    """The recipe's unrolled stage over `calls` consecutive calls."""
    return tuple(f"--policy.memory.bptt_chunks={calls}" if a.startswith("--policy.memory.bptt_chunks=") else a
                 for a in VIEWS_LOST_UNROLL)


ROWS: dict[str, Row] = {
    "lingbot_vla": Row(preset="ablation_lingbot_vla.json", note="no scene prefix: a plain pi0.5-style VLA"),
    "baseline": Row(preset="ablation_baseline.json", note="scene prefix, no training-only heads, prior off"),
    "rep_pred": Row(preset="ablation_rep_pred.json", note="+ L_rep and L_pred"),
    "geo": Row(preset="ablation_rep_pred_geo.json", note="+ L_geo (rep, pred, geo)"),
    "prior": Row(eval_of="geo", eval_args=("--policy.prior_mode=recurrent",), carries_prior=True,
                 note="the geo checkpoint with the recurrent prior on at inference"),
    "full": Row(preset="ablation_full.json", train_args=("--policy.train_prior_mode=warm",), carries_prior=True,
                note="rep, pred, geo, recurrent prior, carried (warm) training prior"),
    "act": Row(policy_type="act", train_args=ACT_ARGS,
        note="LeRobot ACT, random-init ResNet-18 (its cost floor: benchmarks/peer_sizing.py)"),
    # ACT with views lost in training through LeRobot's own dataset.image_transforms: each camera of each sample
    # is blacked out (brightness factor 0) with probability 1/2, or kept. ACT sees one observation per sample, no
    # sequence, so it cannot be trained on "every view lost after the cue" as EvoScene's unrolls are.
    "act_blanked": Row(policy_type="act", train_args=(
        *ACT_ARGS, "--dataset.image_transforms.enable=true", "--dataset.image_transforms.max_num_transforms=1",
        "--dataset.image_transforms.random_order=false",
        '--dataset.image_transforms.tfs={"blank": {"weight": 0.5, "type": "ColorJitter", '
        '"kwargs": {"brightness": [0.0, 0.0]}}, "keep": {"weight": 0.5, "type": "Identity", "kwargs": {}}}'),
        note="LeRobot ACT as the act row, each view of each training sample blanked with probability 0.5 "
             "(dataset.image_transforms)"),
    # The camera-failure recipe (docs/notebook/views_lost.md, variant 8) on a reach task: a cold-trained ceiling
    # that reads the scene into its state, then unrolled calls whose later calls all see no view, with the prior
    # gated, held while blind and trained toward the keypoints of the last call that saw.
    "views_lost_ceiling": Row(preset="ablation_full.json", train_args=(
        "--policy.train_prior_mode=cold", "--policy.scratch.keypoint_presence=true",
        "--policy.memory.scene_to_state=true"),
        note="the views-lost recipe's first stage: full's heads, cold training prior, keypoint presence, scene read "
             "into the state"),
    "views_lost": Row(preset="ablation_full.json", init_of="views_lost_ceiling", steps=400, carries_prior=True,
        train_args=VIEWS_LOST_UNROLL, eval_args=("--policy.inference.action_noise_scale=0",),
        note="the views-lost recipe: the ceiling unrolled 400 steps over 3 calls, every later call blind, "
             "deployed with the one-step write-back, action noise 0"),
    # LeRobot's defaults but for the sizes the CPU budget sets: two observation steps, every frame sampled
    # (drop_n_last_frames defaults to 7, which never samples the final approach of a 17-frame reach episode),
    # down_dims 128/256/512, whose step costs what 32/64/128 costs (the ResNet dominates; 256/512/1024 costs
    # 1.6x more per step: benchmarks/results/peer_sizing_diffusion_cpu.json).
    "diffusion": Row(policy_type="diffusion", train_args=(
        "--policy.pretrained_backbone_weights=null", "--policy.use_group_norm=true",
        "--policy.down_dims=[128,256,512]", "--policy.noise_scheduler_type=DDIM", "--policy.num_inference_steps=10",
        "--policy.crop_shape=[84,84]", "--policy.use_separate_rgb_encoder_per_camera=false", "--policy.n_obs_steps=2",
        "--policy.drop_n_last_frames=0", f"--policy.horizon={CHUNK}", f"--policy.n_action_steps={EXECUTED}"),
        note="LeRobot Diffusion Policy, random-init ResNet-18 with GroupNorm, 10-step DDIM, two observation steps, "
             "every frame sampled"),
}


@dataclass(frozen=True)
class Cell:
    task: str  # a suite task
    randomized: bool


TASKS: dict[str, Cell] = {
    "reach_rand": Cell("reach", True),
    "push_clean": Cell("push", False),
    "pick_place_clean": Cell("pick_place", False),
    "remember_side": Cell("remember_side", True),
    "occluded_reach": Cell("occluded_reach", True),
    "uncovered_reach": Cell("uncovered_reach", True),
}


@dataclass(frozen=True)
class Condition:
    """One evaluation of a cell's checkpoint: the per-view, per-step dropout and extra env / policy flags."""

    dropout: float = 0.0
    env_args: tuple[str, ...] = ()
    policy_args: tuple[str, ...] = ()


def eval_sets(donor_view: str) -> dict[str, dict[str, Condition]]:
    """Every cell runs "base"; `--evals` adds the others (the donor test only on rows that carry the prior)."""
    donor, replaced = "--policy.inference.prior_source=donor", f"--policy.inference.donor_view={donor_view}"
    blanked = f"--env.events=drop_view:{donor_view}@0"
    # Each view blanked per env step; and every view blanked once the policy has re-observed once (it saw the
    # frames of steps 0 and EXECUTED), so from then on only what it carries can guide it.
    lost = {"dropout25": Condition(0.25), "dropout50": Condition(0.5),
            "blind_after_first": Condition(env_args=(f"--env.events=drop_views@{EXECUTED + 1}",))}
    return {
        "base": {"trained": Condition(), "blind": Condition(1.0)},
        "camera_dropout": lost,
        # The paper's App. G: own against another episode's prior at the same step, with all views (own =
        # "trained"), with one view replaced by another episode's frame, and with that view blanked.
        "donor": {"donor": Condition(policy_args=(donor,)),
                  "own_view_replaced": Condition(policy_args=(replaced,)),
                  "donor_view_replaced": Condition(policy_args=(donor, replaced)),
                  "own_view_blanked": Condition(env_args=(blanked,)),
                  "donor_view_blanked": Condition(env_args=(blanked,), policy_args=(donor,))},
        # The camera-failure test (memory tasks): every view black from the step the cue ends.
        "camera_failure": {"dropped_after_cue": Condition(env_args=("--env.events=drop_views@cue",))},
        # Views lost per step and after the first re-observation; on rows that carry a prior, each also with
        # the cold and a donor's prior on the same episodes (the camera-failure pairs, on any task).
        "views_lost": {"trained": Condition(), "dropout50": lost["dropout50"],
                       "blind_after_first": lost["blind_after_first"],
                       "own_view_blanked": Condition(env_args=(blanked,))},
    }


PRIOR_SOURCES = {"cold": "--policy.prior_mode=cold", "donor": "--policy.inference.prior_source=donor"}
PRIOR_SOURCE_SETS = ("views_lost", "camera_failure")  # the sets a prior-carrying row also runs cold and donor


def with_prior_sources(conditions: dict[str, Condition]) -> dict[str, Condition]:
    """Each condition, and the same with the prior cold (`<name>_cold`) and a donor's (`<name>_donor`)."""
    out = dict(conditions)
    for name, c in conditions.items():
        for source, arg in PRIOR_SOURCES.items():
            out[f"{name}_{source}"] = Condition(c.dropout, c.env_args, (*c.policy_args, arg))
    return out


def set_conditions(donor_view: str, name: str, carries_prior: bool) -> dict[str, Condition]:
    """One eval set's conditions for a row: none of the donor test without a carried prior, and the prior-source
    sets with their cold and donor variants with one."""
    if name == "donor" and not carries_prior:
        return {}
    conds = eval_sets(donor_view)[name]
    return with_prior_sources(conds) if carries_prior and name in PRIOR_SOURCE_SETS else conds


def every_condition(donor_view: str) -> dict[str, Condition]:
    """Every condition a cell may have been evaluated under, by name."""
    return {k: c for name in EVAL_SETS for k, c in set_conditions(donor_view, name, True).items()}


EVAL_SETS = tuple(eval_sets("head"))
CAMERA_DROPOUT = tuple(eval_sets("head")["camera_dropout"])
CONDITION_TITLES = {"trained": "0%", "dropout25": "25% per view and step", "dropout50": "50% per view and step",
                    "blind_after_first": "every view after the first re-observation",
                    "dropped_after_cue": "every view after the cue", "blind": "every view",
                    "own_view_blanked": "the donor view lost from the start"}
# The same conditions as a table's "views" column names them.
VIEW_TITLES = {**CONDITION_TITLES, "trained": "all views", "blind": "every view dropped"}
VIEWS_LOST = (*CAMERA_DROPOUT, "dropped_after_cue")  # the conditions of the camera table
DONOR_PAIRS = {"all views": ("trained", "donor"), "view replaced": ("own_view_replaced", "donor_view_replaced"),
               "view blanked": ("own_view_blanked", "donor_view_blanked")}
LOG_FREQ = 25  # steps per logged loss: the training curve each cell keeps
CELL_BUDGET_MIN = 30.0  # the training budget of one cell on this machine; the report flags a cell past it
SIDE_BY_SIDE = 4  # lerobot-evals at once: each renders on one thread; more only queue for the two cores


@dataclass
class Settings:
    out: Path
    episodes: int = 400
    steps: int = 3000
    batch_size: int = 8
    eval_episodes: int = 50
    eval_seed: int = 5000
    extra_train_args: list[str] = field(default_factory=list)
    evals: tuple[str, ...] = ("base",)
    donor_view: str = "head"
    msaa_samples: int | None = None  # render anti-aliasing of recording and evaluation; None: the suite's default

    def conditions(self, row: Row) -> dict[str, Condition]:
        return {k: c for name in self.evals for k, c in set_conditions(self.donor_view, name, row.carries_prior).items()}


def record(s: Settings, name: str) -> Path:
    """The task's one recording (teacher data on: the heads of some rows need it), shared by every row."""
    cell = TASKS[name]
    root = s.out / "data" / name
    if not (root / "meta" / "info.json").is_file():
        root.parent.mkdir(parents=True, exist_ok=True)
        run_timed([sys.executable, "-m", "lerobot_evoscene.data.record_suite", f"--root={root}", f"--repo-id=local/{name}",
                   f"--task={cell.task}", f"--episodes={s.episodes}", "--overwrite",
                   *(["--randomized"] if cell.randomized else []),
                   *([f"--msaa-samples={s.msaa_samples}"] if s.msaa_samples is not None else [])],
                  s.out / "data" / f"{name}.log")
    return root


def train_args(s: Settings, row: Row, data: Path, name: str, seed: int, out: Path, init: Path | None = None) -> list:
    steps = row.steps or s.steps
    args = [f"--dataset.repo_id=local/{name}", f"--dataset.root={data}", f"--output_dir={out}", f"--steps={steps}",
            f"--batch_size={s.batch_size}", f"--save_freq={steps}", f"--seed={seed}", "--wandb.enable=false",
            f"--log_freq={LOG_FREQ}"]
    if row.preset:
        args = [f"--config_path={CONFIGS / row.preset}", *args, f"--policy.chunk_size={CHUNK}",
                f"--policy.n_action_steps={EXECUTED}", *([f"--policy.path={init}"] if init else [])]
    else:
        args = [f"--policy.type={row.policy_type}", "--policy.device=cpu", "--policy.push_to_hub=false",
                "--num_workers=1", *args]
    return [*args, *row.train_args, *s.extra_train_args]


def prepare_teachers(row: Row, cmd_args: list, data: Path, name: str) -> None:
    """Teacher targets of the row's heads, computed once per recording (the training-only heads read them)."""
    if not row.preset:
        return
    import draccus
    from lerobot.configs.train import TrainPipelineConfig

    # --policy.path (a curriculum's starting weights) is lerobot-train's own flag, not a config field.
    keep = [str(a) for a in cmd_args if not str(a).startswith(("--config_path", "--output_dir", "--policy.path"))]
    p = draccus.parse(TrainPipelineConfig, config_path=str(CONFIGS / row.preset), args=keep).policy
    if getattr(p, "loss_hooks", None):
        from lerobot_evoscene.data.precompute_teachers import precompute_teachers
        from lerobot_evoscene.teachers.cache import default_cache_path

        if Path(p.teacher_cache or default_cache_path(data, p.teacher)).is_file():
            return  # every row uses the tiny sizes, so one file serves them all

        precompute_teachers(data, f"local/{name}", teacher=p.teacher, image_size=p.image_size,
                            template_bank_size=p.template_bank_size, scene_decoder_tokens=p.scene_decoder_tokens,
                            teacher_model_path=p.teacher_model_path, output=p.teacher_cache)


def eval_command(s: Settings, cell: Cell, policy: Path, out: Path, dropout: float, extra: tuple[str, ...]) -> list:
    msaa = (f"--env.msaa_samples={s.msaa_samples}",) if s.msaa_samples is not None else ()
    return suite_eval_command(policy, out, cell.task, cell.randomized, episodes=s.eval_episodes, seed=s.eval_seed,
                              view_dropout=dropout, extra=(*extra, *msaa))


def checkpoint_params(ckpt: Path) -> int:
    from safetensors import safe_open

    with safe_open(str(ckpt / "model.safetensors"), framework="pt") as f:
        return sum(math.prod(f.get_slice(k).get_shape()) for k in f.keys())


def train_once(s: Settings, row: Row, data: Path, name: str, seed: int, train_dir: Path,
               init: Path | None = None) -> dict:
    """lerobot-train of one row into `train_dir` (from the checkpoint `init`, if given), unless its `train.json`
    (beside it) says it ran: the command, wall time, mean update and data seconds per step, parameters."""
    timing = train_dir.parent / "train.json"
    if timing.is_file():
        return json.loads(timing.read_text())
    if train_dir.exists():  # an interrupted run: lerobot-train refuses an existing folder without --resume
        import shutil

        shutil.rmtree(train_dir)
    args = train_args(s, row, data, name, seed, train_dir, init)
    prepare_teachers(row, args, data, name)
    train_dir.parent.mkdir(parents=True, exist_ok=True)
    log = train_dir.parent / "train.log"
    wall = run_timed([BIN / "lerobot-train", *args], log)
    windows = [(float(u), float(d)) for u, d in LOG.findall(log.read_text())][1:]
    info = {"train_wall_s": round(wall, 1), "command": "lerobot-train " + " ".join(str(a) for a in args),
            "updt_s": round(statistics.mean(u for u, _ in windows), 4) if windows else None,
            "data_s": round(statistics.mean(d for _, d in windows), 4) if windows else None,
            "params": checkpoint_params(train_dir / "checkpoints" / "last" / "pretrained_model"),
            "loss_by_step": train_losses(log.read_text(), LOG_FREQ)}
    write_json(timing, info)
    return info


def trained_budget(info: dict, s: Settings) -> tuple[int, int]:
    """The steps and batch size a cell's checkpoint was trained with, read from its training command: a cell
    evaluated again from a kept training folder may run under other flags. The runner's flags otherwise."""
    flags = dict(a.split("=", 1) for a in info.get("command", "").split() if a.startswith("--") and "=" in a)
    return int(flags.get("--steps", s.steps)), int(flags.get("--batch_size", s.batch_size))


def read_successes(eval_dir: Path) -> dict:
    """One lerobot-eval run's per-episode successes (in episode order, so two runs pair up), n and rate."""
    info = json.loads((eval_dir / "eval_info.json").read_text())
    successes = [bool(x) for x in info["per_task"][0]["metrics"]["successes"]]
    return {"successes": successes, "n": len(successes), "pc_success": info["overall"]["pc_success"]}


def run_cell(s: Settings, name: str, row_name: str, seed: int) -> dict:
    from lerobot_evoscene.envs.tasks import make_task

    cell, row = TASKS[name], ROWS[row_name]
    folder = s.out / name / row_name / f"seed{seed}"
    result_file = folder / "cell.json"
    runs = s.conditions(row)
    if result_file.is_file():
        done = json.loads(result_file.read_text())
        if set(runs) <= set(done["eval"]):
            print(f"[{name} / {row_name} / seed {seed}] done before, kept", flush=True)
            return done
    print(f"[{name} / {row_name} / seed {seed}]", flush=True)
    folder.mkdir(parents=True, exist_ok=True)
    data = record(s, name)
    trained_by = row.eval_of or row_name
    train_dir = s.out / name / trained_by / f"seed{seed}" / "train"
    ckpt = train_dir / "checkpoints" / "last" / "pretrained_model"
    if row.eval_of and not (train_dir.parent / "train.json").is_file():
        raise SystemExit(f"row {row_name!r} evaluates the {row.eval_of!r} checkpoint: run that row first "
                         f"(put it before {row_name!r} in --rows).")
    init_of, init_train, init = ROWS[trained_by].init_of, None, None
    if init_of:  # the stage it starts from, trained once per task and seed; its time counts in this cell's budget
        init_dir = s.out / name / init_of / f"seed{seed}" / "train"
        init_train = train_once(s, ROWS[init_of], data, name, seed, init_dir)
        init = init_dir / "checkpoints" / "last" / "pretrained_model"
    train = train_once(s, ROWS[trained_by], data, name, seed, train_dir, init)
    todo = {k: (eval_command(s, cell, ckpt, folder / f"eval_{k}", c.dropout, (*row.eval_args, *c.policy_args,
                                                                             *c.env_args)), folder / f"eval_{k}.log")
            for k, c in runs.items() if not (folder / f"eval_{k}" / "eval_info.json").is_file()}
    batches = list(todo.items())
    for i in range(0, len(batches), SIDE_BY_SIDE):
        run_side_by_side(dict(batches[i:i + SIDE_BY_SIDE]), env=SCRIPT_ENV)
    # Every evaluation this cell has had, including those of eval sets asked for by an earlier run.
    known = every_condition(s.donor_view)
    evals = {k: read_successes(folder / f"eval_{k}") for k in known
             if (folder / f"eval_{k}" / "eval_info.json").is_file()}
    steps, batch_size = trained_budget(train, s)
    result = {"task": name, "suite_task": cell.task, "randomized": cell.randomized, "row": row_name,
              "row_note": row.note, "seed": seed, "steps": steps, "batch_size": batch_size,
              "episodes_recorded": s.episodes, "eval_seed": s.eval_seed, "chance": make_task(cell.task).chance,
              "trained_by": trained_by, "eval_args": list(row.eval_args), "donor_view": s.donor_view,
              "conditions": {k: asdict(known[k]) for k in evals}, "train": train, "eval": evals,
              **({"init_of": init_of, "init_train": init_train} if init_of else {})}
    write_json(result_file, result)
    print(f"  trained {evals['trained']['pc_success']:.0f}%  every view dropped {evals['blind']['pc_success']:.0f}%"
          f"  ({evals['trained']['n']} episodes; training {train['train_wall_s'] / 60:.1f} min)", flush=True)
    return result


def paired_difference(successes: list[bool], against: list[bool]) -> dict:
    """`successes` against `against` on the same episodes: points, episodes won and lost, sign-test p."""
    pairs = list(zip(successes, against, strict=True))
    won, lost = sum(a and not b for a, b in pairs), sum(b and not a for a, b in pairs)
    return {"diff_pc": round(100 * (won - lost) / len(pairs), 1), "won": won, "lost": lost,
            "sign_test_p": round(sign_test_p(won, lost), 4)}


def success_rate(successes: list[bool]) -> dict:
    """Per-episode successes -> rate in percent with its 95% Wilson interval."""
    from lerobot_evoscene.tools.success_stats import wilson_percent

    k, n = sum(successes), len(successes)
    return {"pc": round(100 * k / n, 1), "wilson_95_pc": wilson_percent(k, n), "n": n}


def _paired_cell(cells: list[dict], c: dict, row: str) -> dict | None:
    """`row`'s cell on the same task, seed and evaluation episodes as cell `c`, if it ran."""
    return next((b for b in cells if b["task"] == c["task"] and b["seed"] == c["seed"] and b["row"] == row
                 and b["eval_seed"] == c["eval_seed"]), None)


def cell_train_s(c: dict) -> float:
    """A cell's training seconds, counting the stage it started from (`init_of`)."""
    return c["train"]["train_wall_s"] + (c.get("init_train") or {}).get("train_wall_s", 0.0)


def total_train_min(cells) -> float:
    """Minutes of training over cells, from their raw wall times (not the sum of each cell's rounded minutes)."""
    return round(sum(cell_train_s(c) for c in cells) / 60, 1)


def report(out: Path, baseline: str = "baseline") -> dict:
    cells = [json.loads(f.read_text()) for f in sorted(out.glob("*/*/seed*/cell.json"))]
    gone = sorted({c["row"] for c in cells if c["row"] not in ROWS})
    if gone:  # a removed variant's cells stay on disk; their numbers are in the notebook
        print(f"left out of the report, rows this runner no longer has: {', '.join(gone)}")
        cells = [c for c in cells if c["row"] in ROWS]
    rows = []
    for c in cells:
        t = c["eval"]["trained"]
        rate = success_rate(t["successes"])
        entry = {"task": c["task"], "row": c["row"], "seed": c["seed"], "success_pc": rate["pc"],
                 "wilson_95_pc": rate["wilson_95_pc"], "n": rate["n"],
                 "blind_pc": c["eval"]["blind"]["pc_success"], "chance_pc": round(100 * c["chance"], 1),
                 "train_min": round(cell_train_s(c) / 60, 1), "updt_s": c["train"]["updt_s"],
                 "params": c["train"]["params"]}
        of = ROWS[c["row"]].eval_of
        entry["over_budget"] = not of and entry["train_min"] > CELL_BUDGET_MIN
        same = _paired_cell(cells, c, of) if of else None
        if same is not None:  # what the row's own evaluation setting changes on the very checkpoint
            entry["vs_checkpoint_row"] = {"row": of, **{
                name: paired_difference(c["eval"][name]["successes"], same["eval"][name]["successes"])
                for name in c["eval"] if name in same["eval"]}}
        base = _paired_cell(cells, c, baseline)
        if base is not None and c["row"] != baseline and base["eval"]["trained"]["n"] == t["n"]:
            entry["vs_baseline"] = paired_difference(t["successes"], base["eval"]["trained"]["successes"])
        dropout = {k: success_rate(c["eval"][k]["successes"]) for k in ("trained", *VIEWS_LOST, "blind")
                   if k in c["eval"]}
        if len(dropout) > 2:
            for k, r in dropout.items():
                if base is not None and c["row"] != baseline and k in base["eval"]:
                    r["vs_baseline"] = paired_difference(c["eval"][k]["successes"], base["eval"][k]["successes"])
            entry["camera_dropout"] = dropout
        donor = {name: {"own": success_rate(c["eval"][own]["successes"]),
                        "donor": success_rate(c["eval"][other]["successes"]),
                        "own_vs_donor": paired_difference(c["eval"][own]["successes"], c["eval"][other]["successes"])}
                 for name, (own, other) in DONOR_PAIRS.items() if own in c["eval"] and other in c["eval"]}
        if donor:
            entry["donor"] = {"view": c.get("donor_view"), **donor}
        sources = prior_sources(c["eval"])
        if sources:
            entry["prior_sources"] = sources
        rows.append(entry)
    # One family per printed table: the rows against the baseline, the rows against their checkpoint's row, the
    # donor tests.
    holm_family([r["vs_baseline"] for r in rows if "vs_baseline" in r])
    holm_family([d for r in rows if "vs_checkpoint_row" in r for k, d in r["vs_checkpoint_row"].items() if k != "row"])
    holm_family([r["donor"][name]["own_vs_donor"] for r in rows if "donor" in r for name in DONOR_PAIRS
                 if name in r["donor"]])
    holm_family([p[k] for r in rows for p in r.get("prior_sources", {}).values() for k in PRIOR_SOURCE_PAIRS if k in p])
    peers = recipe_against_peers(cells)
    holm_family(peers)
    result = {"cells": rows, "total_train_min": total_train_min(c for c in cells if not ROWS[c["row"]].eval_of),
              **({"recipe_against_peers": peers} if peers else {})}
    write_json(out / "report.json", result)
    print("| task | row | seed | success (95% Wilson) | every view dropped | chance | vs baseline (won/lost, p, Holm) "
          "| training | step |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        vs = r.get("vs_baseline")
        vs_s = paired_text(vs) if vs else "-"
        step = f"{r['updt_s']:.2f} s" if r["updt_s"] else "-"
        print(f"| {r['task']} | {r['row']} | {r['seed']} | {r['success_pc']:.0f}% ({r['wilson_95_pc'][0]:.0f}-"
              f"{r['wilson_95_pc'][1]:.0f}) | {r['blind_pc']:.0f}% | {r['chance_pc']:.0f}% | {vs_s} | "
              f"{r['train_min']:.1f} min | {step} |")
    print(f"total training: {result['total_train_min']:.1f} min")
    for r in rows:
        if r["over_budget"]:
            print(f"over the {CELL_BUDGET_MIN:.0f}-minute training budget: {r['task']} / {r['row']} / seed "
                  f"{r['seed']} ({r['train_min']:.1f} min)")
    for r in rows:
        if "vs_checkpoint_row" in r:
            v = r["vs_checkpoint_row"]
            print(f"{r['task']} / {r['row']} / seed {r['seed']} against {v['row']} (the same checkpoint): "
                  + ", ".join(f"{VIEW_TITLES.get(k, k)} {paired_text(d)}" for k, d in v.items() if k != "row"))
    _print_dropout_and_donor(rows)
    if peers:
        print(f"\n{RECIPE_ROW} against the better of {', '.join(PEER_ROWS)} per condition, seeds pooled:")
        print("| task | views | seeds | recipe | better peer | recipe - peer (won/lost, p, Holm) | one-sided p (worse) |")
        print("|---|---|---|---|---|---|---|")
        for d in peers:
            print(f"| {d['task']} | {VIEW_TITLES.get(d['condition'], d['condition'])} | "
                  f"{', '.join(map(str, d['seeds']))} | {rate_text(d['recipe'])} | "
                  f"{d['peer']} {rate_text(d['peer_rate'])} | {paired_text(d)} | {d['worse_p']:.3f} |")
    return result


RECIPE_ROW = "views_lost"
PEER_ROWS = ("act", "act_blanked")


def better_of(runs: dict[str, list[bool]]) -> str:
    """The row whose pooled per-episode successes are the most (the first of a tie)."""
    return max(runs, key=lambda row: sum(runs[row]))


def recipe_against_peers(cells: list[dict]) -> list[dict]:
    """Per task and condition, the recipe row against the better peer row (higher pooled rate, among the peer
    rows evaluated under that condition on every seed), episode by episode over the training seeds both have
    run, with a one-sided sign test for "the recipe is worse"."""
    out = []
    for task in sorted({c["task"] for c in cells if c["row"] == RECIPE_ROW}):
        ours = {c["seed"]: c for c in cells if c["task"] == task and c["row"] == RECIPE_ROW}
        peers = {peer: {c["seed"]: c for c in cells if c["task"] == task and c["row"] == peer} for peer in PEER_ROWS}
        for name in ("trained", *VIEWS_LOST, "own_view_blanked", "blind"):
            seeds = sorted(s for s, c in ours.items() if name in c["eval"])
            options = {peer: [x for s in seeds for x in theirs[s]["eval"][name]["successes"]]
                       for peer, theirs in peers.items()
                       if seeds and all(s in theirs and name in theirs[s]["eval"]
                                        and theirs[s]["eval_seed"] == ours[s]["eval_seed"] for s in seeds)}
            if not options:
                continue
            better = better_of(options)
            mine = [x for s in seeds for x in ours[s]["eval"][name]["successes"]]
            d = paired_difference(mine, options[better])
            out.append({"task": task, "condition": name, "seeds": seeds, "peer": better, "recipe": success_rate(mine),
                        "peer_rate": success_rate(options[better]), **d,
                        "worse_p": round(sign_test_p_worse(d["won"], d["lost"]), 4)})
    return out


PRIOR_SOURCE_PAIRS = tuple(f"vs_{source}" for source in PRIOR_SOURCES)


def prior_sources(evals: dict) -> dict:
    """Per condition run with the cold or a donor's prior too: the three rates on the same episodes, and the
    carried prior against each."""
    out = {}
    for name in evals:
        other = {src: evals.get(f"{name}_{src}") for src in PRIOR_SOURCES}
        if not any(other.values()):
            continue
        entry = {"recurrent": success_rate(evals[name]["successes"])}
        for src, run in other.items():
            if run:
                entry[src] = success_rate(run["successes"])
                entry[f"vs_{src}"] = paired_difference(evals[name]["successes"], run["successes"])
        out[name] = entry
    return out


def rate_text(r: dict) -> str:
    """A success_rate as the tables print it: '84% (71-92)'."""
    return f"{r['pc']:.0f}% ({r['wilson_95_pc'][0]:.0f}-{r['wilson_95_pc'][1]:.0f})"


def paired_text(d: dict, digits: int = 2) -> str:
    """A paired_difference as the tables print it: '+8 pts (7/3, p=0.34, Holm=1.00)', with the Holm-corrected p of
    its table's family when it has one; a p below the printed precision as 'p<0.01' rather than 'p=0.00'."""
    floor = 10.0 ** -digits

    def p_text(p: float) -> str:
        return f"<{floor:.{digits}f}" if p < floor / 2 else f"={p:.{digits}f}"

    holm = f", Holm{p_text(d['holm_p'])}" if "holm_p" in d else ""
    return f"{d['diff_pc']:+.0f} pts ({d['won']}/{d['lost']}, p{p_text(d['sign_test_p'])}{holm})"


def holm_family(diffs: list[dict]) -> None:
    """Adds `holm_p` to each paired_difference of one printed table (one family of comparisons)."""
    for d, p in zip(diffs, holm_adjust([d["sign_test_p"] for d in diffs])):
        d["holm_p"] = round(p, 4)


def _print_dropout_and_donor(rows: list[dict]) -> None:
    dropped = [r for r in rows if "camera_dropout" in r]
    if dropped:
        failure = [k for k in VIEWS_LOST if k not in CAMERA_DROPOUT and any(k in r["camera_dropout"] for r in dropped)]
        names = ("trained", *CAMERA_DROPOUT, *failure, "blind")
        print("\ncamera dropout, success (95% Wilson):")
        print("| task | row | seed | " + " | ".join(CONDITION_TITLES[k] for k in names) + " |")
        print("|---|---|---|" + "---|" * len(names))
        for r in dropped:
            cells = [rate_text(r["camera_dropout"][k]) if k in r["camera_dropout"] else "-" for k in names]
            print(f"| {r['task']} | {r['row']} | {r['seed']} | " + " | ".join(cells) + " |")
    carried = [r for r in rows if "prior_sources" in r]
    if carried:
        print("\ncarried against cold and donor prior, same checkpoint and episodes, success (95% Wilson):")
        print("| task | row | seed | views | carried | cold | donor | carried - cold (won/lost, p, Holm) "
              "| carried - donor |")
        print("|---|---|---|---|---|---|---|---|---|")
        for r in carried:
            for name, d in r["prior_sources"].items():
                cells = [rate_text(d[k]) if k in d else "-" for k in ("recurrent", *PRIOR_SOURCES)]
                pairs = [paired_text(d[k]) if k in d else "-" for k in PRIOR_SOURCE_PAIRS]
                print(f"| {r['task']} | {r['row']} | {r['seed']} | {VIEW_TITLES.get(name, name)} | "
                      + " | ".join(cells + pairs) + " |")
    donors = [r for r in rows if "donor" in r]
    if donors:
        print("\nprior-content (donor) test, success (95% Wilson):")
        print("| task | row | seed | views | own prior | donor prior | own - donor (won/lost, p, Holm) |")
        print("|---|---|---|---|---|---|---|")
        for r in donors:
            for name in DONOR_PAIRS:
                if name in r["donor"]:
                    d = r["donor"][name]
                    views = name.replace("view ", f"{r['donor']['view']} view ", 1) if name != "all views" else name
                    print(f"| {r['task']} | {r['row']} | {r['seed']} | {views} | {rate_text(d['own'])} | "
                          f"{rate_text(d['donor'])} | {paired_text(d['own_vs_donor'])} |")


def parse_list(text: str, known: dict, what: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    unknown = [x for x in names if x not in known]
    if unknown or not names:
        raise SystemExit(f"unknown {what} {unknown or text!r}; choose from {list(known)}")
    return names


def add_budget_args(p: argparse.ArgumentParser, steps: int) -> None:
    """What every cell of a runner shares: its training and evaluation budget, and `--report`."""
    p.add_argument("--steps", type=int, default=steps, help="lerobot-train steps of every cell")
    p.add_argument("--batch-size", type=int, default=8)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--eval-seed", type=int, default=5000)
    p.add_argument("--train-arg", action="append", default=[], help="extra lerobot-train argument for every cell")
    p.add_argument("--report", action="store_true", help="only write the tables of the cells done so far")


def run_cells(run_cell, s: Settings, tasks: list[str], rows: list[str], seeds: list[int]) -> None:
    """`run_cell(s, task, row, seed)` over every cell a runner was asked for, task by task, then seed by seed,
    so a task's recording and its rows' cells finish before the next task starts."""
    s.out.mkdir(parents=True, exist_ok=True)
    for task in tasks:
        for seed in seeds:
            for row in rows:
                run_cell(s, task, row, seed)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--tasks", default="reach_rand", help=f"comma-separated, from {list(TASKS)}")
    p.add_argument("--rows", default="baseline,geo,prior,act,diffusion", help=f"comma-separated, from {list(ROWS)}")
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--episodes", type=int, default=400, help="recorded demonstrations per task")
    p.add_argument("--evals", default="base", help=f"comma-separated evaluation sets, from {list(EVAL_SETS)}; "
                   "\"base\" (as trained, every view dropped) always runs")
    p.add_argument("--donor-view", default="head", help="the camera the donor test replaces or blanks")
    p.add_argument("--msaa-samples", type=int, default=None,
                   help="render anti-aliasing of recording and evaluation (a recording given by path keeps its own: "
                        "evaluate with the value it was recorded with)")
    add_budget_args(p, steps=3000)
    a = p.parse_args(argv)
    out = a.out.resolve()
    if a.report:
        report(out)
        return
    tasks, rows = parse_list(a.tasks, TASKS, "tasks"), parse_list(a.rows, ROWS, "rows")
    seeds = [int(x) for x in a.seeds.split(",")]
    from lerobot_evoscene.keys import VIEWS

    if a.donor_view not in VIEWS:
        raise SystemExit(f"--donor-view={a.donor_view!r} is no camera of the suite; choose from {list(VIEWS)}")
    evals = tuple(dict.fromkeys(["base", *parse_list(a.evals, dict.fromkeys(EVAL_SETS), "eval sets")]))
    s = Settings(out, a.episodes, a.steps, a.batch_size, a.eval_episodes, a.eval_seed, a.train_arg, evals,
                 a.donor_view, a.msaa_samples)
    run_cells(run_cell, s, tasks, rows, seeds)
    report(out)


if __name__ == "__main__":
    main()
