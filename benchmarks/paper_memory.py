"""Training memory of the paper preset (Qwen2.5-VL-3B sizes, all 36 layers): one step traced without its memory,
and the trace checked against real float32 runs on this CPU.

    .venv/bin/python benchmarks/paper_memory.py --out benchmarks/results/paper_memory.json
    .venv/bin/python benchmarks/paper_memory.py --check --out benchmarks/results/paper_memory_check_cpu.json
    .venv/bin/python benchmarks/paper_memory.py --preset --out benchmarks/results/paper_memory_preset.json

The plan traces one steady-state `lerobot-train` step (forward, backward, gradient clipping, AdamW step,
zero_grad; the optimizer states exist before it) of the paper preset's architecture at per-process batch 1 and
2, for each setting of
  - precision: `bfloat16` (the VLM stored in bf16, AdamW states in bf16, lerobot-train autocasts in bf16) or
    `mixed_bfloat16` (float32 weights and states, the VLM run under bf16 autocast);
  - `gradient_checkpointing` off or on;
  - the training prior: `warm` (the preset's: a no-grad pass over frame t-P first) or `cold`.
Parameters are fake tensors (torch's FakeTensorMode): every op runs on shapes alone, so 4.2 B parameters cost
no memory here. A dispatch mode counts the bytes of every storage an op creates until its last tensor dies; the
peak of each phase (forward, backward, optimizer) is affine in the batch (activations are per sample), so the
two batches give the largest per-process batch that fits the budget, which is then traced directly to check
(where it overshoots, the fit through batch 1 and the traced batch gives the next one to trace).
AdamW runs with `foreach=True`, what torch picks on CUDA: its update holds one state-sized temporary.

The budget (`--budget-gib`, 70) is what `torch.cuda.max_memory_allocated` may reach on an 80 GB card
(79.6 GiB): the rest is for the CUDA context, cuBLAS workspaces and the caching allocator's fragmentation,
which no trace sees. Kernels are the CPU's: scaled-dot-product attention traces as the fused CPU kernel, which
keeps no L x L matrix for backward, as the fused CUDA kernels do not.

`--preset` traces the paper preset itself: its per-process batch, precision, checkpointing and prior.

`--check` runs the same step for real, in float32 without checkpointing and with the warm prior, at 1, 2 and 4
VLM layers of the real width (the vision tower cut to `--check-vision-depth` blocks so that it fits this
machine), each in a fresh
process whose peak resident memory above its pre-build baseline is the measurement. The CPU overhead the trace
cannot see (allocator slack, oneDNN scratch) is calibrated as one constant on the 1- and 2-layer points; the
4-layer point, not used to calibrate, is predicted from its trace plus that constant.
"""

from __future__ import annotations

import argparse
import itertools
import json
import resource
import subprocess
import sys
import time
import weakref
from pathlib import Path

import torch
from torch import nn
from torch._subclasses.fake_tensor import FakeTensor, FakeTensorMode
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_leaves
from torch.utils.weak import WeakIdKeyDictionary

from lerobot_evoscene.tools.result_file import write_json

REPO = Path(__file__).resolve().parents[1]
PRESET = REPO / "policy_configs" / "evoscene_paper.json"
VIEWS = ("head", "wrist", "external")
STATE_DIM, ACTION_DIM = 10, 4  # a one-arm robot: state and action widths barely move the total
GIB = 2**30
PRECISIONS = ("bfloat16", "mixed_bfloat16")
PRIORS = ("warm", "cold")


def paper_config(layers: int | None = None, vision_depth: int | None = None, scratch: dict | None = None,
                 **overrides):
    """The paper preset at Qwen2.5-VL-3B sizes (random init), three 224 px views; `layers` cuts the VLM depth,
    `scratch` overrides other sizes."""
    from lerobot.configs.types import FeatureType, PolicyFeature

    from lerobot_evoscene.configuration_evoscene import EvoSceneConfig
    from lerobot_evoscene.model.backbone import QWEN2_5_VL_3B_SIZES

    fields = {k: v for k, v in json.loads(PRESET.read_text())["policy"].items() if k != "type"}
    scratch = {**QWEN2_5_VL_3B_SIZES["scratch"], **(scratch or {})}
    if layers is not None:
        scratch["vlm_num_layers"] = layers
    if vision_depth is not None:
        scratch["vision_depth"] = vision_depth
    fields.update(pretrained_backbone_path=None, scratch=scratch, device="cpu", **overrides)
    r = fields["image_size"]
    fields["input_features"] = {
        **{f"observation.images.{v}": PolicyFeature(FeatureType.VISUAL, (3, r, r)) for v in VIEWS},
        "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
    }
    fields["output_features"] = {"action": PolicyFeature(FeatureType.ACTION, (ACTION_DIM,))}
    return EvoSceneConfig.from_fields(**fields)


def build_policy(cfg, fake: bool):
    """The policy with teacher targets bound; `fake`: built on the meta device, then given fake parameters."""
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy
    from lerobot_evoscene.teachers import TeacherCache

    torch.manual_seed(0)
    if not fake:
        policy = EvoScenePolicy(cfg)
    else:
        with torch.device("meta"):
            policy = EvoScenePolicy(cfg)
        mode = FakeTensorMode(allow_non_fake_inputs=True)
        for module in policy.modules():
            for name, p in list(module._parameters.items()):
                if p is not None:
                    with mode:
                        module._parameters[name] = nn.Parameter(torch.empty(p.shape, dtype=p.dtype),
                                                                requires_grad=p.requires_grad)
            for name, b in list(module._buffers.items()):
                if b is not None:
                    with mode:
                        module._buffers[name] = torch.zeros(b.shape, dtype=b.dtype)
    cache = TeacherCache.random(cfg, frames=64, episode_length=32)
    for hook in policy.loss_hooks.values():
        hook.bind_teacher_cache(cache)
    return policy.train()


def training_batch(cfg, b: int) -> dict:
    """A batch as lerobot-train hands it over (real tensors: input checks and grid sizes read their values)."""
    frames = len(cfg.observation_delta_indices or [0])
    lead = (b, frames) if frames > 1 else (b,)
    r, n = cfg.image_size, cfg.tokenizer_max_length
    batch = {f"observation.images.{v}": torch.rand(*lead, 3, r, r) for v in VIEWS}
    batch["observation.state"] = torch.randn(*lead, STATE_DIM)
    if frames > 1:
        batch["observation.state_is_pad"] = torch.zeros(*lead, dtype=torch.bool)
    batch["observation.language.tokens"] = torch.randint(3, 200, (b, n))
    batch["observation.language.attention_mask"] = torch.ones(b, n, dtype=torch.bool)
    batch["action"] = torch.randn(b, cfg.chunk_size, ACTION_DIM)
    batch["action_is_pad"] = torch.zeros(b, cfg.chunk_size, dtype=torch.bool)
    batch["index"] = torch.arange(b) % 32 + 8  # frames inside one episode of the random teacher cache
    batch["episode_index"] = torch.zeros(b, dtype=torch.long)
    return batch


class LiveBytes(TorchDispatchMode):
    """Bytes of the storages ops create, each counted from its first op until its last tensor dies; the peak,
    per phase. Storages that exist before (parameters, buffers) are `known` and never counted."""

    def __init__(self, known):
        super().__init__()
        self._seen = WeakIdKeyDictionary()
        self._refs: dict[int, weakref.ref] = {}
        self._ids = itertools.count()
        for t in known:
            self._seen[t.untyped_storage()] = -1
        self.now, self.phase, self.peaks = 0, "", {}

    def _freed(self, key: int, nbytes: int) -> None:
        self._refs.pop(key, None)
        self.now -= nbytes

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        for t in tree_leaves(out):
            if isinstance(t, torch.Tensor):
                storage = t.untyped_storage()
                if storage not in self._seen:
                    key, nbytes = next(self._ids), storage.nbytes()
                    self._seen[storage] = key
                    self._refs[key] = weakref.ref(storage, lambda _, k=key, n=nbytes: self._freed(k, n))
                    self.now += nbytes
        self.peaks[self.phase] = max(self.peaks.get(self.phase, 0), self.now)
        return out


class ScalarReads(TorchDispatchMode):
    """A fake tensor has no value: the loss logs' `.item()` read 0 (nothing the step computes depends on them)."""

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func is torch.ops.aten._local_scalar_dense.default and isinstance(args[0], FakeTensor):
            return False if args[0].dtype == torch.bool else 0
        return func(*args, **(kwargs or {}))


def optimizer(policy):
    from dataclasses import asdict

    preset = policy.config.get_optimizer_preset()
    kwargs = {k: v for k, v in asdict(preset).items() if k != "grad_clip_norm"}
    return torch.optim.AdamW(policy.get_optim_params(), foreach=True, **kwargs), preset.grad_clip_norm


def training_step(policy, batch, opt, clip: float, until: str = "optimizer", phase=lambda name: None):
    """One lerobot-train step: forward (its accelerator autocasts a bf16 policy in bf16), backward, gradient
    clipping, the optimizer step and zero_grad; `until="backward"` stops before the optimizer. `phase(name)` is
    called as each phase starts. Returns the loss, detached."""
    device_type = next(policy.parameters()).device.type
    phase("forward")
    with torch.autocast(device_type, dtype=torch.bfloat16, enabled=policy.config.dtype == "bfloat16"):
        loss, _ = policy.forward(batch)
    phase("backward")
    loss.backward()
    loss = loss.detach()
    if until == "optimizer":
        phase("optimizer")
        torch.nn.utils.clip_grad_norm_(policy.get_optim_params(), clip)
        opt.step()
        opt.zero_grad()
    return loss


def step_memory(policy, batch, until: str = "optimizer") -> dict:
    """One steady-state training step: each phase's peak of parameters, optimizer states and what the step
    allocates (activations, gradients, temporaries)."""
    opt, clip = optimizer(policy)
    params = policy.get_optim_params()
    for p in params:  # the states a second step starts with, made without a traced step
        p.grad = torch.zeros_like(p)
    opt.step()
    opt.zero_grad()
    states = [v for state in opt.state.values() for v in state.values() if torch.is_tensor(v)]
    tracker = LiveBytes(itertools.chain(policy.parameters(), policy.buffers(), states))
    with ScalarReads(), tracker:
        training_step(policy, batch, opt, clip, until, phase=lambda name: setattr(tracker, "phase", name))
    param_bytes = sum(p.numel() * p.element_size() for p in policy.parameters())
    static = param_bytes + sum(t.numel() * t.element_size() for t in states)
    return {"parameters_gib": param_bytes / GIB, "optimizer_states_gib": (static - param_bytes) / GIB,
            "phase_peak_gib": {k: (static + v) / GIB for k, v in tracker.peaks.items() if k},
            "peak_gib": (static + max(tracker.peaks.values())) / GIB}


def traced(b: int, **config) -> dict:
    t = time.time()
    cfg = paper_config(**config)
    out = step_memory(build_policy(cfg, fake=True), training_batch(cfg, b))
    print(f"  traced batch {b} {config}: peak {out['peak_gib']:.1f} GiB "
          f"{ {k: round(v, 1) for k, v in out['phase_peak_gib'].items()} } ({time.time() - t:.0f} s)", flush=True)
    return out


def largest_batch(one: dict, other: dict, b_other: int, budget: float) -> int:
    """Per phase peak(B) = a + s B through batch 1 and batch `b_other`; the largest B with every phase inside the
    budget."""
    best = None
    for phase, p1 in one["phase_peak_gib"].items():
        slope = (other["phase_peak_gib"][phase] - p1) / (b_other - 1)
        if p1 > budget:
            return 0
        if slope > 1e-6:
            fit = int(1 + (budget - p1) // slope)
            best = fit if best is None else min(best, fit)
    return best if best is not None else 1 << 16


def plan(budget: float) -> dict:
    rows = []
    for precision, ckpt, prior in itertools.product(PRECISIONS, (False, True), PRIORS):
        setting = dict(dtype=precision, gradient_checkpointing=ckpt, train_prior_mode=prior)
        one, two = traced(1, **setting), traced(2, **setting)
        fit = largest_batch(one, two, 2, budget)
        slopes = {k: two["phase_peak_gib"][k] - v for k, v in one["phase_peak_gib"].items()}
        row = {**setting, "parameters_gib": round(one["parameters_gib"], 2),
               "per_sample_gib": round(max(slopes.values()), 3),  # the steepest phase: activations
               "peak_gib_at_batch": {"1": round(one["peak_gib"], 2), "2": round(two["peak_gib"], 2)},
               "affine_fit_batch": fit}
        b, tried = fit, set()
        while b >= 2 and b not in tried:  # the extrapolation checked by tracing the batch it picks
            tried.add(b)
            at = traced(b, **setting)
            row["peak_gib_at_batch"][str(b)] = round(at["peak_gib"], 2)
            row["peak_phase"] = max(at["phase_peak_gib"], key=at["phase_peak_gib"].get)
            if at["peak_gib"] <= budget:
                break
            # Overshot (the peak grows faster than batches 1 and 2 said): refit through batch 1 and this one.
            b = min(b - 1, largest_batch(one, at, b, budget))
        row["largest_batch"] = b if fit >= 1 else 0
        rows.append(row)
    return {"budget_gib": budget, "rows": rows}


def preset_point(budget: float) -> dict:
    """The paper preset itself (its per-process batch, precision, checkpointing and prior), traced."""
    preset = json.loads(PRESET.read_text())
    fields = preset["policy"]
    setting = dict(dtype=fields["dtype"], gradient_checkpointing=fields.get("gradient_checkpointing", False),
                   train_prior_mode=fields["train_prior_mode"])
    at = traced(preset["batch_size"], **setting)
    return {"budget_gib": budget, "batch_size": preset["batch_size"], **setting,
            "peak_gib": round(at["peak_gib"], 2),
            "phase_peak_gib": {k: round(v, 2) for k, v in at["phase_peak_gib"].items()},
            "fits": at["peak_gib"] <= budget}


QUANTITIES = {"step": "optimizer", "forward_backward": "backward"}  # what a child runs until
# The check's step, whatever the preset's switches: float32, no checkpointing, the warm prior.
CHECK_SETTING = dict(dtype="float32", gradient_checkpointing=False, train_prior_mode="warm")


def child(a) -> None:
    """One real float32 step in this fresh process; prints peak resident memory above the pre-build baseline."""
    cfg = paper_config(layers=a.layers, vision_depth=a.vision_depth, **CHECK_SETTING)
    batch = training_batch(cfg, a.batch)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB -> GiB
    policy = build_policy(cfg, fake=False)
    built = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    step_memory(policy, batch, a.until)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(json.dumps({"measured_gib": peak - base, "after_build_gib": built - base}))


def check(layer_points: list[int], vision_depth: int, b: int) -> dict:
    """Per quantity (the whole step's peak; the peak before the optimizer, where activations weigh most):
    trace and measure each depth, calibrate the CPU overhead on all but the last depth, predict the last."""
    setting = dict(vision_depth=vision_depth, **CHECK_SETTING)
    result = {"batch": b, "vision_depth": vision_depth}
    for quantity, until in QUANTITIES.items():
        points = []
        for layers in layer_points:
            t = time.time()
            trace = traced(b, layers=layers, **setting)
            traced_gib = max(v for k, v in trace["phase_peak_gib"].items()
                             if until == "optimizer" or k != "optimizer")
            run = subprocess.run([sys.executable, __file__, "--child", "--layers", str(layers), "--vision-depth",
                                  str(vision_depth), "--batch", str(b), "--until", until],
                                 capture_output=True, text=True, check=True)
            real = json.loads(run.stdout.strip().splitlines()[-1])
            points.append({"layers": layers, "traced_gib": round(traced_gib, 3),
                           "measured_gib": round(real["measured_gib"], 3), "seconds": round(time.time() - t)})
            print(f"  {quantity}, {layers} layers: traced {traced_gib:.2f} GiB, measured "
                  f"{real['measured_gib']:.2f} GiB", flush=True)
        calib, held_out = points[:-1], points[-1]
        overhead = sum(p["measured_gib"] - p["traced_gib"] for p in calib) / len(calib)
        predicted = held_out["traced_gib"] + overhead
        error = abs(predicted - held_out["measured_gib"]) / held_out["measured_gib"]
        result[quantity] = {
            "points": points, "cpu_overhead_gib": round(overhead, 3),
            "held_out": {"layers": held_out["layers"], "predicted_gib": round(predicted, 3),
                         "measured_gib": held_out["measured_gib"], "relative_error": round(error, 4)},
            "within_15_percent": error <= 0.15}
    return result


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget-gib", type=float, default=70.0)
    p.add_argument("--check", action="store_true", help="trace against real float32 runs at reduced depth")
    p.add_argument("--preset", action="store_true", help="trace the paper preset at its own batch and switches")
    p.add_argument("--check-layers", default="1,2,4", help="VLM depths of the check; the last is held out")
    p.add_argument("--check-vision-depth", type=int, default=4)
    p.add_argument("--check-batch", type=int, default=8)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--layers", type=int, help=argparse.SUPPRESS)
    p.add_argument("--vision-depth", type=int, help=argparse.SUPPRESS)
    p.add_argument("--batch", type=int, help=argparse.SUPPRESS)
    p.add_argument("--until", choices=list(QUANTITIES.values()), default="optimizer", help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path)
    a = p.parse_args(argv)
    if a.child:
        return child(a)
    t = time.time()
    if a.check:
        result = check([int(x) for x in a.check_layers.split(",")], a.check_vision_depth, a.check_batch)
        command = (f"python benchmarks/paper_memory.py --check --check-layers {a.check_layers} "
                   f"--check-vision-depth {a.check_vision_depth} --check-batch {a.check_batch}")
    elif a.preset:
        result = preset_point(a.budget_gib)
        command = f"python benchmarks/paper_memory.py --preset --budget-gib {a.budget_gib:g}"
    else:
        result = plan(a.budget_gib)
        command = f"python benchmarks/paper_memory.py --budget-gib {a.budget_gib:g}"
    result = {"command": command, "torch": torch.__version__, "seconds": round(time.time() - t), **result}
    print(json.dumps(result, indent=1))
    if a.out:
        write_json(a.out, result)


if __name__ == "__main__":
    main()
