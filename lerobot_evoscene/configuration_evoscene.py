"""EvoSceneConfig: every setting of EvoScene-VLA as a LeRobot policy config field.

Defaults are the tiny CPU preset; `policy_configs/evoscene_paper.json` holds the paper's Appendix A values.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.optim.optimizers import AdamWConfig
from lerobot.policies.rtc.configuration_rtc import RTCConfig

logger = logging.getLogger(__name__)

BACKBONE_FAMILIES = ("qwen2_5_vl",)
PRIOR_MODES = ("recurrent", "cold")
PRIOR_CARRIES = ("replace", "gated")  # see lerobot_evoscene/memory/prior_carry.py
PRIOR_SOURCES = ("own", "donor")  # see lerobot_evoscene/prior_donor.py
TRAIN_PRIOR_MODES = ("cold", "warm", "stored", "bptt")
TIME_SAMPLINGS = ("uniform", "beta")
DTYPES = ("float32", "bfloat16", "mixed_bfloat16")
KEYPOINT_ROUTES = ("prefix", "state", "both")
EXPERT_TIME_CONDITIONINGS = ("mlp", "sinusoidal", "mlp_silu")
KEY_FRAME_SAMPLINGS = ("fixed", "sampled")  # see lerobot_evoscene/model/key_frame_offsets.py


class EvoSceneConfigError(Exception):
    """A config field holds a value EvoScene cannot run with; the message names the field and the fix.

    Not a ValueError on purpose: draccus turns a ValueError or TypeError raised while it builds the config into
    "Couldn't instantiate class EvoSceneConfig" and drops the message, so lerobot-train would never show it.
    Any other exception reaches its "Could not decode" report with the message in it."""


# Switches that only failed variants used, removed from the config. A checkpoint or preset written before has
# them in its config.json: at the old default the key is dropped with one log line; any other value is refused,
# naming the commit that last had the switch (`git checkout` it to rerun that variant; docs/notebook/ has the
# numbers). Each maps to (old default, last commit).
REMOVED_FIELDS: dict[str, tuple[object, str]] = {
    "carry_lr_scale": (1.0, "7c87dfe"),
    "bptt_decision_weight": (1.0, "7c87dfe"),
    "write_back_steps": (None, "7c87dfe"),
    "bptt_write_back": ("one_step", "7c87dfe"),  # "euler" and "deployed" removed; "one_step" is the only write-back
    "prior_carry_init_keep": (0.5, "7c87dfe"),  # the gated carry's initial keep, now PRIOR_CARRY_INIT_KEEP
}


def check_removed_switch(name: str, value) -> None:
    """A removed switch read from a file: at its old default (or null) it is dropped with a log line; any other
    value is refused, naming the commit that last had it."""
    default, commit = REMOVED_FIELDS[name]
    if value is None:
        return
    if value != default:
        raise EvoSceneConfigError(
            f"`{name}`={value!r} (default {default!r}, last in commit {commit}) is a removed switch of a variant "
            "that did not pay (docs/notebook/). This version cannot reproduce it: run that commit "
            f"(git checkout {commit}), or delete the key from the config.json to load the rest."
        )
    logger.info("config: dropped the removed switch `%s` (at its old default %r)", name, value)

@dataclass
class ScratchConfig:
    """The random-init backbone and the from-scratch visual path (`--policy.scratch.*`).

    The vlm_* / vision_* sizes build the VLM when `pretrained_backbone_path` is None (a pretrained backbone
    brings its own). The keypoints and the shift are for random-init backbones, which cannot localise alone;
    off by default, the image path is then exactly Qwen2.5-VL's.
    """

    vlm_hidden_size: int = 128
    vlm_num_layers: int = 4
    vlm_num_heads: int = 4
    vlm_num_kv_heads: int = 2
    vlm_intermediate_size: int = 256
    vlm_vocab_size: int = 272
    # RMSNorm epsilon of the random-init VLM (Qwen2.5-VL-3B: 1e-6). The expert's norms use the same value.
    vlm_rms_norm_eps: float = 1e-5
    vision_depth: int = 2
    vision_hidden_size: int = 64
    vision_num_heads: int = 2
    vision_intermediate_size: int = 128
    # K spatial-softmax keypoints per view from a small conv stem (GroupNorm, coordinate channels) that reads
    # each camera at its native resolution (model/visual_keypoints.py); 0 = off.
    keypoints_per_view: int = 0
    # Where the keypoints go: "prefix" appends K tokens to each view's image tokens (masked as that view's
    # image tokens everywhere, g_depth included); "state" adds every view's (x, y) to the expert's state token
    # r_t (its input grows by V*K*2); "both" does both. With a prefix route a view's image segment holds the
    # merged patches plus K tokens, and g_depth's memory counts them; the template bank and the scene-decoder
    # queries follow the teacher's patch grid and keep their sizes.
    keypoint_route: str = "both"
    keypoint_channels: int = 16  # width of the conv stem
    # Each keypoint also says how strongly its feature fired (a soft maximum of its logit map), so what is in
    # view (a lamp's colour) reaches the policy beside where it is; the state route's input then grows by V*K*3.
    keypoint_presence: bool = False
    # Training augmentation: shift every view by up to this many pixels (edge-replicated), per sample; 0 = off.
    random_shift_px: int = 0


@dataclass
class MemoryConfig:
    """The memory recipe beyond the paper (`--policy.memory.*`; lerobot_evoscene/memory/, docs/usage.md)."""

    # Consecutive control calls one sample of train_prior_mode="bptt" unrolls (memory/truncated_bptt.py).
    bptt_chunks: int = 3
    # How the written-back scene becomes the next prior (memory/prior_carry.py): "replace" the paper's
    # ẑ^(k_K); "gated" a learned update gate between the old prior and ẑ^(k_K).
    prior_carry: str = "replace"
    # A call that saw no view hands on the prior it started from, not its write-back (memory/prior_carry.py).
    hold_prior_when_blind: bool = False
    # A deployed chunk writes back the one-step scene estimate BPTT trains on (a scene-only pass of one Euler step
    # over its kept prefix), instead of the joint pass's scene integrated over num_inference_steps. The two differ,
    # and a route trained on one reads the other badly (docs/notebook/views_lost.md, variant 7).
    one_step_write_back: bool = False
    # The corrected scene s_p also enters the expert's state token through a zero-initialised projection, a
    # direct route to what the prior carries (memory/scene_to_state.py).
    scene_to_state: bool = False
    # The same map into the keypoint features of the state token's input, where a checkpoint that reads a cue
    # from its keypoints' presence already looks; needs keypoints routed to the state.
    scene_to_keypoints: bool = False
    # Privileged (memory/cue_recall.py): weight of a loss that trains the scene-to-keypoints route to write
    # back the keypoint features a counterfactual recording with the cue kept in view shows at the same frame.
    # 0: off. `cue_recall_targets`: that file; empty, the training dataset's
    # <root>/teachers/cue_recall.safetensors (lerobot_evoscene.memory.cue_recall_targets writes it).
    cue_recall_weight: float = 0.0
    cue_recall_targets: str = ""
    # Not privileged (memory/lost_view_recall.py): weight of a loss that trains the same route, on the calls of a
    # BPTT unroll that see no view, toward the keypoints the unroll's last seeing call saw. 0: off.
    lost_view_recall_weight: float = 0.0
    # Scale of the noise the scene tokens are integrated from wherever a scene is written back as a prior: at
    # inference, in the warm training prior (the deployed path) and in BPTT's write-back. 1.0 is the paper's
    # draw. The scene target z_0 = LN(ŝ) is one value per observation, so a draw only adds error to what is
    # carried: 0 integrates from the noise's mean, a write-back that is a function of the prefix alone
    # (docs/notebook/memory.md, variant 14). Training's flow-matching noise is not scaled.
    scene_noise_scale: float = 1.0
    # Views lost in training (memory/lost_views.py), on the policy's inputs only: each view of a training call
    # blanked with `train_view_dropout`; and with `train_views_lost` a call sees no view at all where its prior
    # was carried from a call that saw them (bptt's later calls; a warm or stored prior). 0: off.
    train_view_dropout: float = 0.0
    train_views_lost: float = 0.0


@dataclass
class InferenceOptions:
    """Inference and evaluation-only options (`--policy.inference.*`); none changes training."""

    # Scale of the noise the action chunk is integrated from (a sampling temperature); 1.0 is the paper's
    # draw. Where the learned chunk distribution has two modes (remember_side's two pads) a draw picks either;
    # 0 integrates from the noise's mean, one chunk per observation (docs/notebook/memory.md, variant 27).
    action_noise_scale: float = 1.0
    # Early re-planning (lerobot_evoscene/replanning.py, beyond the paper): > 0 re-observes at the key frames
    # inside the executed horizon and drops the queue when the prior mismatch exceeds this value. 0: off.
    replan_mismatch: float = 0.0
    # The prior-content test (lerobot_evoscene/prior_donor.py): "donor" starts each row's chunk from another
    # episode's carried prior; `donor_view` also takes that camera's frame from it. "own": as deployed.
    prior_source: str = "own"
    donor_view: str = ""


GROUPS = {"scratch": ScratchConfig, "memory": MemoryConfig, "inference": InferenceOptions}
# A field that moved into a group, by its old top-level name (a config.json written before the groups, or a
# flat --policy.<name> on the command line): the group it lives in now.
MOVED_FIELDS: dict[str, str] = {f.name: group for group, cls in GROUPS.items() for f in fields(cls)}
_GROUP_DEFAULTS = {group: cls() for group, cls in GROUPS.items()}



def migrate_flat_cli_args(args: list[str]) -> list[str]:
    """Command-line arguments with each `--policy.<name>` of a field that moved into a group rewritten to
    `--policy.<group>.<name>`, one line on stderr for each; a removed switch stops the command with its commit.
    LeRobot's commands import the plugin before they parse, so an old command line keeps working. Another
    `--policy.type` keeps its own fields untouched."""
    types = [a.split("=", 1)[1] for a in args if a.startswith("--policy.type=")]
    if types and types[-1] != "evoscene":
        return list(args)
    out = []
    for arg in args:
        name = arg[len("--policy."):].split("=", 1)[0] if arg.startswith("--policy.") else ""
        if name in REMOVED_FIELDS:
            # The parser would stop here too, with "unrecognized arguments"; this says why and what to run.
            raise SystemExit(f"error: --policy.{name} is a removed switch (last in commit {REMOVED_FIELDS[name][1]}; "
                             "docs/notebook/ has its results). Drop it, or run that commit to reproduce the variant.")
        if name in MOVED_FIELDS:
            new = f"--policy.{MOVED_FIELDS[name]}.{name}"
            print(f"evoscene: --policy.{name} is {new} now; reading it as that.", file=sys.stderr)
            arg = new + arg[len("--policy.") + len(name):]
        out.append(arg)
    return out

def default_key_frame_offsets(n_action_steps: int, num_key_frames: int) -> list[int]:
    """Evenly spaced offsets ending at the executed step count, so k_K is the next prior's frame.

    Offset k names the scene after k actions of the chunk have run (frame t+k).
    """
    return [math.ceil(n_action_steps * (i + 1) / num_key_frames) for i in range(num_key_frames)]


def _same_path(a: str, b: str) -> bool:
    return Path(a).expanduser().resolve() == Path(b).expanduser().resolve()


@PreTrainedConfig.register_subclass("evoscene")
@dataclass
class EvoSceneConfig(PreTrainedConfig):
    # --- inputs -------------------------------------------------------------------------------------
    # Camera keys in prefix order; empty means every VISUAL input feature, in dataset order.
    views: list[str] = field(default_factory=list)
    image_size: int = 112  # images are resized to this square size; a multiple of 28 (14 px patches, 2x2 merge)
    tokenizer_max_length: int = 32
    # None: the backbone's own tokenizer when a pretrained backbone is given, else the built-in byte tokenizer.
    tokenizer_name: str | None = None

    # --- horizon ------------------------------------------------------------------------------------
    n_obs_steps: int = 1
    chunk_size: int = 16  # H + 1 action tokens
    n_action_steps: int = 16  # actions executed per chunk = re-observation period
    num_key_frames: int = 3  # K
    # Scene key frames k_1 < ... < k_K in 1..chunk_size; empty -> evenly spaced, ending at n_action_steps.
    key_frame_offsets: list[int] = field(default_factory=list)
    # "fixed": the paper's, training uses key_frame_offsets. "sampled": each training sample draws K offsets
    # from 1..chunk_size and the scene tokens embed the offset; inference co-denoises at key_frame_offsets
    # and, when a different count ran, denoises the scene at that count in a short scene-only pass.
    key_frame_sampling: str = "fixed"

    # --- scene prefix -------------------------------------------------------------------------------
    # False removes the scene state altogether (no obs slots, prior slots or scene tokens): the prefix is
    # [images, language] and the policy is a plain pi0.5-style VLA on the same backbone, the paper's
    # LingBot-VLA baseline row. Needs scene_tokens=false, both prior modes "cold" and no loss hooks.
    scene_prefix: bool = True
    n_obs_slots: int = 4  # N_obs per view
    n_prior_slots: int = 8  # N_prior
    # Co-denoise K x N_prior scene tokens with the actions (EvoScene). False drops them from the expert's
    # suffix (a stateless pi0.5-style baseline: no scene FM, so prior_mode must be "cold").
    scene_tokens: bool = True
    prior_mode: str = "recurrent"  # inference: "recurrent" writes ẑ^(k_K) back; "cold" = prior-off ablation
    # training: "cold" learned embeddings; "warm" deployed path on frame t-P; "stored" the scene frame t-P handed
    # on in the previous pass over the data (lerobot_evoscene/memory/scene_prior_store.py); "bptt" unrolls
    # `bptt_chunks` consecutive control calls with the gradient through each written-back prior
    # (lerobot_evoscene/memory/truncated_bptt.py).
    train_prior_mode: str = "cold"
    memory: MemoryConfig = field(default_factory=MemoryConfig)
    inference: InferenceOptions = field(default_factory=InferenceOptions)
    # Real-time chunking guidance (LeRobot's RTCConfig); lerobot-rollout's RTC engine sets it. None: off.
    rtc_config: RTCConfig | None = None

    # --- backbone (VLM) -----------------------------------------------------------------------------
    backbone: str = "qwen2_5_vl"
    # Local folder or repo id of pretrained weights (e.g. Qwen/Qwen2.5-VL-3B-Instruct); None -> random init
    # sized by `scratch`.
    pretrained_backbone_path: str | None = None
    scratch: ScratchConfig = field(default_factory=ScratchConfig)
    freeze_vision_encoder: bool = False
    # RoPE base of the VLM prefix and the action expert; 0 -> the backbone's own (Qwen2.5-VL-3B: 1e6, the
    # random-init VLM: 1e4). LingBot-VLA rotates both with base 1e4 whatever the Qwen config says.
    rope_theta: float = 0.0

    # --- LingBot-VLA initialisation (model/lingbot_init.py) -----------------------------------------
    # Local folder of a LingBot-VLA checkpoint (safetensors, possibly sharded with model.safetensors.index.json,
    # e.g. robbyant/lingbot-vla-4b): its VLM, action expert and state / action / time projections replace the
    # initial weights; scene slots, scene-token embeddings, the keypoint stem and training-only heads stay new.
    # Strict: an unknown tensor, a missing one or another shape is an error. The Qwen2.5-VL config and
    # tokenizer still come from `pretrained_backbone_path` (LingBot-VLA's own `tokenizer_path`).
    pretrained_lingbot_path: str | None = None
    # LingBot-VLA zero-pads state and action to its max_state_dim / max_action_dim (75). True loads the leading
    # state_dim / action_dim columns (rows for the output) of its state and action projections: exact for the
    # state; LingBot-VLA's padded action inputs carried noise, which this policy's narrower input has not.
    lingbot_slice_robot_dims: bool = False

    # --- action expert ------------------------------------------------------------------------------
    expert_width: int = 64
    expert_depth: int = 0  # 0 -> as deep as the VLM (layer-wise attention to the prefix cache)
    expert_num_heads: int = 0  # 0 -> as many query heads as the VLM; head_dim and KV heads follow the VLM
    expert_intermediate_size: int = 0  # 0 -> 4 x expert_width
    # What the expert's AdaRMS norms are conditioned on: "mlp" = Linear-SiLU-Linear of the sine-cosine flow-time
    # features; "sinusoidal" = the features themselves (LingBot-VLA's released form, adanorm_time without
    # separate_time_proj); "mlp_silu" = Linear-SiLU-Linear-SiLU (LingBot-VLA's separate_time_proj).
    expert_time_conditioning: str = "mlp"
    # True: a noisy action token is MLP([action_in(a^τ), sincos(τ)]), pi0's action-time MLP (LingBot-VLA's
    # released form); False: action_in(a^τ), τ entering through the AdaRMS norms only.
    action_time_mlp: bool = False

    # --- flow matching ------------------------------------------------------------------------------
    num_inference_steps: int = 10  # Euler steps
    time_sampling: str = "uniform"  # the paper samples τ ~ U[0,1]; "beta" is the pi0.5 recipe
    min_period: float = 4e-3
    max_period: float = 4.0

    # --- losses -------------------------------------------------------------------------------------
    # Training-only heads, by loss-hook name (see lerobot_evoscene.supervision). Empty: action + scene FM only.
    loss_hooks: list[str] = field(default_factory=list)
    lambda_geo: float = 0.04
    lambda_rep: float = 0.10
    lambda_pred: float = 0.10
    lambda_scene_fm: float = 0.01
    # Frozen teacher whose precomputed features the anchors match: "sim_geometry" (rendered depth and camera
    # parameters), "sim_objects" (those plus where each task object shows, from a recording made with
    # --teacher-objects) or "hf_depth" (a transformers depth model from a local folder); see
    # lerobot_evoscene.teachers.
    teacher: str = "sim_geometry"
    teacher_model_path: str | None = None  # local folder of the depth model, for teacher="hf_depth"
    # Precomputed teacher features; None -> <dataset root>/teachers/<teacher>.safetensors, written by
    # `python -m lerobot_evoscene.data.precompute_teachers`.
    teacher_cache: str | None = None
    template_bank_size: int = 0  # q_tmpl of g_depth, one per depth patch; 0 -> (image_size/14)^2 (256 at 224 px)
    scene_decoder_tokens: int = 0  # q_dec of g_3D per view; 0 -> VLM image tokens per view, (image_size/28)^2
    aux_width: int = 0  # width of g_3D, g_depth and the Scene Predictor; 0 -> half the VLM hidden size
    aux_num_heads: int = 4
    decoder_depth: int = 1  # layers of g_3D and of g_depth
    predictor_depth: int = 2  # layers of the Scene Predictor
    pred_layer_norm: bool = True  # L_pred on per-token LayerNormed features as L_rep; False: the paper's raw L1

    # --- precision and memory -------------------------------------------------------------------------
    # The VLM's precision; the action expert, the flow-matching losses and the scene write-back always run in
    # float32. "float32"; "bfloat16": VLM weights stored in bf16 (half the memory, no float32 master copy;
    # lerobot-train then autocasts in bf16); "mixed_bfloat16": float32 weights (the optimizer updates a float32
    # master copy) with the VLM's forward autocast to bf16.
    dtype: str = "float32"
    # Recompute each VLM layer, vision block and expert layer in the backward pass instead of keeping its
    # activations: training memory for about a third more compute. Training only; inference is unchanged.
    gradient_checkpointing: bool = False

    # --- optimizer (Appendix A: AdamW, constant lr 1e-4) --------------------------------------------
    optimizer_lr: float = 1e-4
    optimizer_betas: tuple[float, float] = (0.9, 0.95)
    optimizer_eps: float = 1e-8
    optimizer_weight_decay: float = 1e-2
    optimizer_grad_clip_norm: float = 1.0

    # --- load-only keys: no constructor or command-line option, never in a saved config.json ----------
    # A config.json written before a switch was removed, or before the groups above, has top-level keys this
    # version does not offer. draccus refuses unknown keys, so each is declared init=False (draccus sets such
    # fields after construction) and __setattr__ maps what a file sets: a removed switch is checked
    # (check_removed_switch), a moved field goes into its group. Nothing is kept under the old name.
    for _name in (*REMOVED_FIELDS, *MOVED_FIELDS):
        __annotations__[_name] = "Any"
        locals()[_name] = field(default=None, init=False, repr=False)
    del _name

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    @classmethod
    def from_fields(cls, **fields) -> EvoSceneConfig:
        """A config from a preset's `policy` block or keyword arguments, for scripts and tests: a group given as a
        dict (`scratch={...}`) overrides that group's defaults, a group's field named flat
        (`keypoints_per_view=16`) goes into its group, and a `type` key is ignored."""
        fields.pop("type", None)
        groups = {}
        for g in GROUPS:
            given = fields.pop(g, None) or {}
            groups[g] = dict(given if isinstance(given, dict) else dataclasses.asdict(given))
        for name in [n for n in fields if n in MOVED_FIELDS]:
            groups[MOVED_FIELDS[name]][name] = fields.pop(name)
        return cls(**fields, **{g: GROUPS[g](**v) for g, v in groups.items()})

    def __setattr__(self, name: str, value) -> None:
        if name in REMOVED_FIELDS:
            check_removed_switch(name, value)
            value = None
        elif name in MOVED_FIELDS:
            if value is not None:
                self._move_into_group(name, value)
            value = None
        super().__setattr__(name, value)

    def _move_into_group(self, name: str, value) -> None:
        group_name = MOVED_FIELDS[name]
        group = getattr(self, group_name)
        # The group is built before load-only keys are set: a value away from its default there came from the
        # command line, which wins over the file.
        if getattr(group, name) == getattr(_GROUP_DEFAULTS[group_name], name):
            setattr(group, name, value)
        if not getattr(self, "_logged_move", False):
            object.__setattr__(self, "_logged_move", True)
            logger.info("config: read a file written before the option groups; its top-level keys of the "
                        "from-scratch path, the memory recipe and the inference options now live under scratch, "
                        "memory and inference (e.g. `%s` is `%s.%s`)", name, group_name, name)

    def _save_pretrained(self, save_directory: Path) -> None:
        super()._save_pretrained(save_directory)
        path = Path(save_directory) / "config.json"
        saved = json.loads(path.read_text())
        load_only = {*REMOVED_FIELDS, *MOVED_FIELDS}
        path.write_text(json.dumps({k: v for k, v in saved.items() if k not in load_only}, indent=4))

    def __post_init__(self):
        super().__post_init__()
        self.check()

    def check(self) -> None:
        """Every field against the others, one check per group; each names the field and the fix. Runs on
        construction and again when a policy is built (validate_features), after a file's load-only keys moved
        into their groups."""
        self._check_backbone()
        self._check_horizon()
        self._check_scene_state()
        self._check_memory()
        self._check_inference_options()
        self._check_supervision()

    def _check_backbone(self) -> None:
        """The VLM, the from-scratch visual path, the expert and its flow-matching time."""
        for name, allowed in (("backbone", BACKBONE_FAMILIES), ("dtype", DTYPES),
                              ("scratch.keypoint_route", KEYPOINT_ROUTES),
                              ("expert_time_conditioning", EXPERT_TIME_CONDITIONINGS),
                              ("time_sampling", TIME_SAMPLINGS)):
            self._check_choice(name, allowed)
        if self.rope_theta < 0:
            raise EvoSceneConfigError(f"`rope_theta` must be >= 0 (0 = the backbone's own), got {self.rope_theta}.")
        self._check_lingbot_init()
        for name in ("scratch.keypoints_per_view", "scratch.random_shift_px"):
            if self._value(name) < 0:
                raise EvoSceneConfigError(f"`{name}` must be >= 0 (0 = off), got {self._value(name)}.")
        sc = self.scratch
        if sc.keypoint_channels <= 0:
            raise EvoSceneConfigError(f"`scratch.keypoint_channels` must be positive, got {sc.keypoint_channels}.")
        if sc.vlm_hidden_size % sc.vlm_num_heads or sc.vlm_num_heads % sc.vlm_num_kv_heads:
            raise EvoSceneConfigError(
                "`scratch.vlm_hidden_size` must be divisible by `scratch.vlm_num_heads`, and that by "
                f"`scratch.vlm_num_kv_heads` (got {sc.vlm_hidden_size}, {sc.vlm_num_heads}, {sc.vlm_num_kv_heads})."
            )

    def _check_horizon(self) -> None:
        """Sizes, the chunk and its key frames."""
        for name in ("chunk_size", "n_action_steps", "num_key_frames", "n_obs_slots", "n_prior_slots",
                     "num_inference_steps", "tokenizer_max_length", "expert_width"):
            if self._value(name) <= 0:
                raise EvoSceneConfigError(f"`{name}` must be positive, got {self._value(name)}.")
        if self.n_obs_steps != 1:
            raise EvoSceneConfigError(
                f"`n_obs_steps` must be 1 (got {self.n_obs_steps}): EvoScene carries history in its recurrent "
                "scene prior, not in stacked frames."
            )
        if self.image_size <= 0 or self.image_size % 28 != 0:
            raise EvoSceneConfigError(
                f"`image_size` must be a positive multiple of 28 (14 px patches merged 2x2), got {self.image_size}; "
                "try 112 or 224."
            )
        if self.n_action_steps > self.chunk_size:
            raise EvoSceneConfigError(
                f"`n_action_steps` ({self.n_action_steps}) is larger than `chunk_size` ({self.chunk_size}): a chunk "
                "cannot execute more actions than it predicts. Lower n_action_steps or raise chunk_size."
            )
        if not self.key_frame_offsets:
            self.key_frame_offsets = default_key_frame_offsets(self.n_action_steps, self.num_key_frames)
        offsets = list(self.key_frame_offsets)
        if len(offsets) != self.num_key_frames:
            raise EvoSceneConfigError(
                f"`key_frame_offsets` has {len(offsets)} entries but `num_key_frames` is {self.num_key_frames}; "
                "give one offset per key frame or leave key_frame_offsets empty for the default."
            )
        if any(b <= a for a, b in zip(offsets, offsets[1:])) or offsets[0] < 1 or offsets[-1] > self.chunk_size:
            raise EvoSceneConfigError(
                f"`key_frame_offsets` {offsets} must be strictly increasing within 1..chunk_size "
                f"({self.chunk_size}); offset k names the scene after k executed actions."
            )
        self._check_key_frame_sampling()

    def _check_scene_state(self) -> None:
        """The scene prefix, the co-denoised scene tokens and the inference prior."""
        self._check_choice("prior_mode", PRIOR_MODES)
        if not self.scene_prefix:
            wrong = [f"{k}={v!r}" for k, v in (("scene_tokens", self.scene_tokens), ("prior_mode", self.prior_mode),
                                                ("train_prior_mode", self.train_prior_mode),
                                                ("loss_hooks", self.loss_hooks))
                     if v not in (False, "cold", [])]
            if wrong:
                raise EvoSceneConfigError(
                    f"`scene_prefix`=false removes the scene slots, but {', '.join(wrong)} needs them; set "
                    "scene_tokens=false, prior_mode=\"cold\", train_prior_mode=\"cold\" and loss_hooks=[] with it."
                )
        if not self.scene_tokens and self.prior_mode == "recurrent":
            raise EvoSceneConfigError(
                "`scene_tokens`=false leaves nothing to write back as a prior; set prior_mode=\"cold\" with it."
            )

    def _check_memory(self) -> None:
        """Carrying the scene in training and the routes beyond the paper (docs/usage.md, memory tasks)."""
        self._check_choice("train_prior_mode", TRAIN_PRIOR_MODES)
        self._check_choice("memory.prior_carry", PRIOR_CARRIES)
        m = self.memory
        if m.bptt_chunks < 2:
            raise EvoSceneConfigError(
                f"`memory.bptt_chunks` must be >= 2 (got {m.bptt_chunks}): an unroll of one control call has no "
                "written-back prior to differentiate through. Memory tasks need >= 3 (cue, delay, decision)."
            )
        if not self.scene_tokens and self.train_prior_mode != "cold":
            raise EvoSceneConfigError(
                f"`train_prior_mode`={self.train_prior_mode!r} carries the co-denoised scene tokens into the next "
                "chunk, but `scene_tokens`=false has none; set train_prior_mode=\"cold\" with it."
            )
        if not self.scene_tokens and m.prior_carry != "replace":
            raise EvoSceneConfigError(
                f"`memory.prior_carry`={m.prior_carry!r} gates the written-back scene into the next prior, but "
                "`scene_tokens`=false writes none back; set memory.prior_carry=\"replace\" with it."
            )
        if m.scene_to_state and not self.scene_prefix:
            raise EvoSceneConfigError(
                "`memory.scene_to_state`=true reads the prior slots' corrected scene s_p into the expert's state "
                "token, but `scene_prefix`=false builds no prior slots; set memory.scene_to_state=false with it."
            )
        if not m.lost_view_recall_weight >= 0.0:
            raise EvoSceneConfigError(
                f"`memory.lost_view_recall_weight` must be >= 0 (got {m.lost_view_recall_weight}); 0 turns it off."
            )
        if m.lost_view_recall_weight and not (m.scene_to_keypoints and self.train_prior_mode == "bptt"):
            raise EvoSceneConfigError(
                f"`memory.lost_view_recall_weight`={m.lost_view_recall_weight} trains the scene-to-keypoints route on "
                "the blind calls of a BPTT unroll toward what its seeing call saw; it needs "
                "memory.scene_to_keypoints=true and train_prior_mode=\"bptt\" (with memory.train_views_lost > 0), "
                "or memory.lost_view_recall_weight=0."
            )
        if m.hold_prior_when_blind and not self.scene_prefix:
            raise EvoSceneConfigError(
                "`memory.hold_prior_when_blind`=true keeps a blind call's prior, but `scene_prefix`=false carries "
                "none; set memory.hold_prior_when_blind=false with it."
            )
        if m.scene_to_keypoints and not (self.scene_prefix and self.keypoints_in_state):
            raise EvoSceneConfigError(
                "`memory.scene_to_keypoints`=true adds the prior slots' corrected scene s_p to the keypoint "
                "features of the expert's state token, so it needs prior slots (scene_prefix=true) and keypoints "
                "routed to the state (scratch.keypoints_per_view > 0, scratch.keypoint_route \"state\" or "
                f"\"both\"); got scene_prefix={self.scene_prefix}, scratch.keypoints_per_view="
                f"{self.scratch.keypoints_per_view}, scratch.keypoint_route={self.scratch.keypoint_route!r}. Set "
                "those, or memory.scene_to_keypoints=false."
            )
        if not m.cue_recall_weight >= 0.0:
            raise EvoSceneConfigError(
                f"`memory.cue_recall_weight` must be >= 0 (got {m.cue_recall_weight}); 0 turns cue recall off."
            )
        if m.cue_recall_weight and not m.scene_to_keypoints:
            raise EvoSceneConfigError(
                f"`memory.cue_recall_weight`={m.cue_recall_weight} trains the scene-to-keypoints route, but "
                "memory.scene_to_keypoints=false builds none; set memory.scene_to_keypoints=true (with keypoints "
                "in the state) or memory.cue_recall_weight=0."
            )
        if m.prior_carry == "gated" and self.train_prior_mode not in ("warm", "bptt"):
            raise EvoSceneConfigError(
                f"`memory.prior_carry`=\"gated\" learns its gate from a loss on a carried prior, which "
                f"train_prior_mode={self.train_prior_mode!r} never differentiates; the gate would stay at its "
                "initial value. Train it with train_prior_mode=\"bptt\" or \"warm\"."
            )
        for name in ("train_view_dropout", "train_views_lost"):
            if not 0.0 <= getattr(m, name) <= 1.0:
                raise EvoSceneConfigError(f"`memory.{name}` is a probability in [0, 1] (0: off), got "
                                          f"{getattr(m, name)}.")
        if m.train_views_lost and self.train_prior_mode not in ("warm", "stored", "bptt"):
            raise EvoSceneConfigError(
                f"`memory.train_views_lost`={m.train_views_lost} blinds calls whose prior was carried from a call "
                f"that saw, but train_prior_mode={self.train_prior_mode!r} carries none; use \"bptt\", \"warm\" or "
                "\"stored\", or memory.train_view_dropout for blanking without a carried prior."
            )
        if m.scene_noise_scale < 0:
            raise EvoSceneConfigError(f"`memory.scene_noise_scale` must be >= 0 (1.0: the paper's draw; 0: the "
                                      f"noise's mean), got {m.scene_noise_scale}.")

    def _check_inference_options(self) -> None:
        """Inference and evaluation options: the donor test, the action noise, early re-planning."""
        self._check_choice("inference.prior_source", PRIOR_SOURCES)
        inf = self.inference
        if inf.prior_source == "donor" and self.prior_mode != "recurrent":
            raise EvoSceneConfigError(
                "`inference.prior_source`=\"donor\" swaps the carried prior between episodes, but `prior_mode`="
                f"{self.prior_mode!r} carries none; set prior_mode=\"recurrent\" with it."
            )
        if inf.replan_mismatch < 0:
            raise EvoSceneConfigError(
                f"`inference.replan_mismatch` must be >= 0 (0 = off), got {inf.replan_mismatch}; the prior mismatch "
                "is a mean squared distance (0 = the observation agreed with the prediction, about 2 = unrelated "
                "scenes)."
            )
        if inf.action_noise_scale < 0:
            raise EvoSceneConfigError(f"`inference.action_noise_scale` must be >= 0 (1.0: the paper's draw; 0: "
                                      f"the noise's mean), got {inf.action_noise_scale}.")

    def _check_supervision(self) -> None:
        """Training-only heads, their weights and their teacher."""
        for w in ("lambda_geo", "lambda_rep", "lambda_pred", "lambda_scene_fm"):
            if self._value(w) < 0:
                raise EvoSceneConfigError(f"`{w}` must be >= 0, got {self._value(w)}.")
        if len(set(self.loss_hooks)) != len(self.loss_hooks):
            raise EvoSceneConfigError(f"`loss_hooks` {self.loss_hooks} names a hook twice; list each hook once.")
        if not self.teacher:
            raise EvoSceneConfigError("`teacher` is empty; use 'sim_geometry' or 'hf_depth'.")
        for name in ("template_bank_size", "scene_decoder_tokens"):
            n = self._value(name)
            if n < 0 or math.isqrt(n) ** 2 != n:
                raise EvoSceneConfigError(
                    f"`{name}` must be a perfect square (a square patch grid, e.g. 256 = 16x16) or 0 for the "
                    f"policy's own patch grid; got {n}."
                )
        for name in ("aux_num_heads", "decoder_depth", "predictor_depth"):
            if self._value(name) <= 0:
                raise EvoSceneConfigError(f"`{name}` must be positive, got {self._value(name)}.")
        aux_width = self.aux_width or self.scratch.vlm_hidden_size // 2
        if self.aux_width < 0 or aux_width % self.aux_num_heads:
            raise EvoSceneConfigError(
                f"`aux_width` ({self.aux_width}, 0 = half the VLM width) must be >= 0 and give a width divisible "
                f"by `aux_num_heads` ({self.aux_num_heads}); got width {aux_width}."
            )
        if "pred" in self.loss_hooks and not self.scene_tokens:
            raise EvoSceneConfigError(
                "`loss_hooks` has 'pred' but `scene_tokens`=false: the Scene Predictor's targets train the "
                "expert's scene tokens. Drop 'pred' or set scene_tokens=true."
            )
        if self.teacher == "hf_depth" and self.loss_hooks and not self.teacher_model_path:
            raise EvoSceneConfigError(
                "teacher='hf_depth' needs `teacher_model_path`, a local folder with a transformers depth model "
                "(e.g. Depth Anything saved with save_pretrained); nothing is downloaded."
            )

    def _check_key_frame_sampling(self) -> None:
        self._check_choice("key_frame_sampling", KEY_FRAME_SAMPLINGS)
        if self.key_frame_sampling == "fixed":
            return
        if not self.scene_tokens:
            raise EvoSceneConfigError(
                "`key_frame_sampling`=\"sampled\" draws the offsets of the co-denoised scene tokens, but "
                "`scene_tokens`=false has none; keep key_frame_sampling=\"fixed\" with it."
            )
        if self.train_prior_mode in ("stored", "bptt"):
            raise EvoSceneConfigError(
                f"`train_prior_mode`={self.train_prior_mode!r} hands on each sample's scene after "
                f"warm_prior_period actions, which sampled offsets need not hold; use key_frame_sampling="
                "\"fixed\" with it, or train_prior_mode \"cold\" or \"warm\" with sampled offsets."
            )
        if self.num_key_frames > self.chunk_size:
            raise EvoSceneConfigError(
                f"`num_key_frames` ({self.num_key_frames}) is larger than `chunk_size` ({self.chunk_size}): "
                "sampled offsets are distinct steps of the chunk."
            )

    def _check_lingbot_init(self) -> None:
        # The folder itself is checked when a policy is built for training (model/lingbot_init.py), not here:
        # a checkpoint trained from LingBot-VLA keeps the field in its config.json and must reload where that
        # folder is absent.
        path = self.pretrained_lingbot_path
        if path is None:
            return
        if not str(path).strip():
            raise EvoSceneConfigError(
                "`pretrained_lingbot_path` is empty; give the local folder of a LingBot-VLA checkpoint or null."
            )
        if self.pretrained_backbone_path and _same_path(path, self.pretrained_backbone_path):
            raise EvoSceneConfigError(
                f"`pretrained_backbone_path` and `pretrained_lingbot_path` both name {path!r}. The backbone path "
                "gives the Qwen2.5-VL config and tokenizer LingBot-VLA was built on (its `tokenizer_path`, e.g. "
                "Qwen/Qwen2.5-VL-3B-Instruct); the LingBot-VLA folder gives the weights."
            )
        if not self.pretrained_backbone_path and not self.tokenizer_name:
            raise EvoSceneConfigError(
                "`pretrained_lingbot_path` needs the tokenizer LingBot-VLA's language embedding was trained with: "
                "set `pretrained_backbone_path` to its Qwen2.5-VL folder (LingBot-VLA's `tokenizer_path`), or "
                "`tokenizer_name` explicitly."
            )
        if self.keypoints_in_state:
            raise EvoSceneConfigError(
                f"`scratch.keypoint_route`={self.scratch.keypoint_route!r} widens the state token's input beyond the "
                "robot state, which LingBot-VLA's state projection does not read; use scratch.keypoint_route="
                "\"prefix\" or scratch.keypoints_per_view=0 with `pretrained_lingbot_path`."
            )

    def _value(self, name: str):
        """A field by its dotted name, as on the command line (`memory.prior_carry`)."""
        value = self
        for part in name.split("."):
            value = getattr(value, part)
        return value

    def _check_choice(self, name: str, allowed: tuple[str, ...]) -> None:
        value = self._value(name)
        if value not in allowed:
            raise EvoSceneConfigError(f"`{name}`={value!r} is not supported; choose one of {list(allowed)}.")

    @property
    def keypoints_in_state(self) -> bool:
        """Keypoints are built and widen the expert's state token input (model/visual_keypoints.py's to_state)."""
        return bool(self.scratch.keypoints_per_view) and self.scratch.keypoint_route in ("state", "both")

    # --- LeRobot hooks ------------------------------------------------------------------------------
    @property
    def warm_prior_period(self) -> int:
        """P: frames between two control calls, i.e. how far back the warm prior's source frame lies."""
        return self.n_action_steps

    @property
    def observation_delta_indices(self) -> list[int] | None:
        if self.train_prior_mode == "warm":
            return [-self.warm_prior_period, 0]
        if self.train_prior_mode == "bptt":  # the unroll's control calls: frames t, t+P, ..., t+(W-1)P
            return [i * self.warm_prior_period for i in range(self.memory.bptt_chunks)]
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        if self.train_prior_mode == "bptt":  # every chunk of the unroll cuts its own chunk_size actions
            return list(range((self.memory.bptt_chunks - 1) * self.warm_prior_period + self.chunk_size))
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None

    @property
    def image_keys(self) -> list[str]:
        """Camera keys the prefix consumes, in prefix order."""
        available = [k for k, ft in self.input_features.items() if ft.type is FeatureType.VISUAL]
        if not self.views:
            return available
        keys = [v if v.startswith("observation.") else f"observation.images.{v}" for v in self.views]
        return keys

    def validate_features(self) -> None:
        self.check()
        available = [k for k, ft in self.input_features.items() if ft.type is FeatureType.VISUAL]
        if not available:
            raise EvoSceneConfigError(
                "EvoScene needs at least one camera input (a VISUAL feature such as observation.images.head); "
                f"the input features are {list(self.input_features)}."
            )
        missing = [k for k in self.image_keys if k not in available]
        if missing:
            raise EvoSceneConfigError(
                f"`views` asks for cameras {missing} that the dataset/env does not provide; available cameras: "
                f"{available}. Fix --policy.views or rename the dataset keys with --rename_map."
            )
        donor_view = self.inference.donor_view
        if donor_view and not any(k.endswith(f".{donor_view}") for k in self.image_keys):
            raise EvoSceneConfigError(
                f"`inference.donor_view`={donor_view!r} names no camera of this policy; its cameras are {self.image_keys} "
                "(give the last part, e.g. head)."
            )
        if self.robot_state_feature is None:
            raise EvoSceneConfigError(
                "EvoScene needs a robot state input `observation.state` (the r_t token); none was found in "
                f"{list(self.input_features)}."
            )
        if self.action_feature is None:
            raise EvoSceneConfigError("EvoScene needs an `action` output feature.")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            betas=self.optimizer_betas,
            eps=self.optimizer_eps,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self):
        return None  # constant learning rate (Appendix A)
