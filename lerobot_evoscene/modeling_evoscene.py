"""EvoScenePolicy: LeRobot's face of EvoScene-VLA (training loss, chunked sampling, recurrent scene prior)."""

from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import logging
from collections import deque
from pathlib import Path

import torch
from huggingface_hub import save_torch_state_dict
from huggingface_hub.constants import SAFETENSORS_SINGLE_FILE
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.policies.rtc.modeling_rtc import RTCProcessor
from lerobot.utils.constants import TRAINING_STATE_DIR
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file, save_model
from torch import Tensor, nn

from lerobot_evoscene.checkpoint_checks import EvoSceneCheckpointError, check_trained_with, trained_with
from lerobot_evoscene.configuration_evoscene import EvoSceneConfig, EvoSceneConfigError
from lerobot_evoscene.memory.prior_carry import PRIOR_CARRY_INIT_KEEP
from lerobot_evoscene.memory.lost_view_recall import last_seen, lost_view_recall_loss
from lerobot_evoscene.memory.lost_views import blank_views, lost_view_mask, normal_to_uniform
from lerobot_evoscene.memory.scene_prior_store import STORE_FILE, ScenePriorStore
from lerobot_evoscene.memory.truncated_bptt import split_calls, write_back
from lerobot_evoscene.model.augmentation import random_shift, shift_offsets
from lerobot_evoscene.model.evoscene_model import EvoSceneModel
from lerobot_evoscene.model.flow_matching import interpolate, time_from_uniform, velocity_target
from lerobot_evoscene.model.inputs import EvoSceneInputError, ModelInputs, parse_batch
from lerobot_evoscene.model.key_frame_offsets import offsets_ending_at, sampled_offsets
from lerobot_evoscene.model.lingbot_init import LingbotInitReport, init_from_lingbot, lingbot_checkpoint_files
from lerobot_evoscene.model.scene_prefix import standardize
from lerobot_evoscene.model.training_noise import SampleNoise
from lerobot_evoscene.prior_donor import donor_prior, with_donor_view
from lerobot_evoscene.replanning import MismatchReplanner, prior_mismatch
from lerobot_evoscene.scene_state import RecurrentSceneState
import lerobot_evoscene.processor_evoscene  # noqa: F401  registers the tokenizer step for checkpoint reloads
from lerobot_evoscene.model.tokenizer import (
    BYTE_TOKENIZER_NAME,
    byte_tokenizer_vocab_size,
    load_tokenizer,
    resolve_tokenizer_name,
)

logger = logging.getLogger(__name__)


TRAINING_ONLY_PREFIXES = ("loss_hooks.",)
# Modules beyond the paper whose initialisation is fixed, not random (memory/prior_carry.py, memory/scene_to_state.py):
# a checkpoint saved without one loads with it at that initialisation, for fine-tuning, and says so.
FIXED_INIT_MODULES = {
    "model.prior_carry.": "The gated prior carry is not in the checkpoint (trained with memory.prior_carry=\"replace\"); "
                          "it starts at its fixed initialisation, g = {keep:g}.",
    "model.scene_to_state.": "The scene-to-state route is not in the checkpoint (trained with memory.scene_to_state=false); "
                             "it starts at zero, so the policy acts as that checkpoint did until it is trained.",
    "model.scene_to_keypoints.": "The scene-to-keypoints route is not in the checkpoint (trained with "
                                 "memory.scene_to_keypoints=false); it starts at zero, so the policy acts as that "
                                 "checkpoint did until it is trained.",
}
FIXED_INIT_PREFIXES = tuple(FIXED_INIT_MODULES)
# Training prior modes that keep a ScenePriorStore (saved with, and resumed from, training checkpoints); "bptt"
# starts each unroll from the scene the previous unroll of that episode handed on.
STORED_PRIOR_MODES = ("stored", "bptt")
# The training-noise counter travels with training checkpoints, so a resumed run draws what an uninterrupted
# one would (see model/training_noise.py).
TRAIN_NOISE_FILE = "training_noise_state.safetensors"
# Set while from_pretrained builds a policy whose weights come from its own checkpoint: the LingBot-VLA folder its
# config names (a record of how it was initialised) is then neither read nor needed.
_RELOADING_CHECKPOINT = contextvars.ContextVar("evoscene_reloading_checkpoint", default=False)


def _sample_index(batch: dict, b: int) -> Tensor:
    """(B,) the rows' global frame indices, which key their training draws (row order without them)."""
    index = batch.get("index")
    return index.reshape(-1).cpu() if torch.is_tensor(index) and index.numel() == b else torch.arange(b)


class EvoScenePolicy(PreTrainedPolicy):
    config_class = EvoSceneConfig
    name = "evoscene"

    def __init__(self, config: EvoSceneConfig, dataset_stats=None, dataset_meta=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.image_keys = config.image_keys
        self.state_dim = config.robot_state_feature.shape[0]
        self.action_dim = config.action_feature.shape[0]
        # Checked before the VLM is built, so a wrong folder fails in seconds, not after loading 3 B weights.
        lingbot_files = (lingbot_checkpoint_files(config.pretrained_lingbot_path)
                         if config.pretrained_lingbot_path and not _RELOADING_CHECKPOINT.get() else None)
        if (resolve_tokenizer_name(config.tokenizer_name, config.pretrained_backbone_path) == BYTE_TOKENIZER_NAME
                and config.pretrained_backbone_path is None and config.scratch.vlm_vocab_size < byte_tokenizer_vocab_size()):
            raise EvoSceneConfigError(
                f"`scratch.vlm_vocab_size` ({config.scratch.vlm_vocab_size}) is smaller than the byte-level tokenizer's "
                f"vocabulary ({byte_tokenizer_vocab_size()}); raise it."
            )
        self.model = EvoSceneModel(config, self.state_dim, self.action_dim, num_views=len(self.image_keys),
                                   image_shape=tuple(config.input_features[self.image_keys[0]].shape))
        if config.dtype == "bfloat16":
            self.model.backbone.to(torch.bfloat16)
        self.loss_hooks = self._build_loss_hooks(config, dataset_meta)
        # After the hooks are built, so the summary lists them among the new tensors.
        self.lingbot_init_report: LingbotInitReport | None = (init_from_lingbot(self, lingbot_files)
                                                              if lingbot_files else None)
        self._train_noise = SampleNoise(torch.initial_seed())
        self._prior_store = ScenePriorStore()
        self._cue_recall = None
        if config.memory.cue_recall_weight:
            from lerobot_evoscene.memory.cue_recall import load_for_training

            self._cue_recall = load_for_training(config, dataset_meta, self.image_keys, self.model.keypoints)
        self._scene_state = RecurrentSceneState(config.key_frame_offsets, config.chunk_size, config.n_action_steps)
        self._replanner = MismatchReplanner(config.inference.replan_mismatch, config.key_frame_offsets, config.n_action_steps)
        self.init_rtc_processor()
        self.reset()

    def _build_loss_hooks(self, config: EvoSceneConfig, dataset_meta) -> nn.ModuleDict:
        if not config.loss_hooks:
            return nn.ModuleDict()
        from lerobot_evoscene.supervision.hooks import ModelDims, build_loss_hooks

        dims = ModelDims(
            hidden_size=self.model.hidden_size,
            num_views=len(self.image_keys),
            tokens_per_image=self.model.tokens_per_image,
            state_dim=self.state_dim,
            action_dim=self.action_dim,
        )
        hooks = build_loss_hooks(list(config.loss_hooks), config, dims)
        for hook in hooks.values():
            if hasattr(hook, "bind_dataset"):
                hook.bind_dataset(dataset_meta)
        return hooks

    # --- LeRobot API -------------------------------------------------------------------------------
    def get_optim_params(self):
        return [p for p in self.parameters() if p.requires_grad]

    def reset(self):
        """Start of an episode: clear the action queue and the recurrent prior of every batch row."""
        self._queue: deque[Tensor] = deque()
        # The last chunk's `prior_mismatch` (B,) (None on a cold start), the executed count it settled and its
        # corrected scene s_p (B, N_prior, D).
        self.last_chunk_info: dict = {"prior_mismatch": None, "executed_steps": None, "s_p": None}
        self._scene_state.reset()
        self._replanner.reset()

    @property
    def scene_prior(self) -> Tensor | None:
        """(B, N_prior, D) prior the next chunk starts from after n_action_steps actions; None before the first
        chunk, and always None in cold mode."""
        return self._scene_state.peek_prior()

    def supports_rtc(self) -> bool:
        return True

    def init_rtc_processor(self) -> None:
        """LeRobot's RTC guidance, built from `config.rtc_config` (lerobot-rollout sets it for its RTC engine)."""
        rtc = self.config.rtc_config
        self.rtc_processor = RTCProcessor(rtc) if rtc is not None else None

    def _inputs(self, batch: dict, training: bool) -> ModelInputs:
        return parse_batch(batch, self.image_keys, self.state_dim, self.action_dim, training,
                           known_keys=set(self.config.input_features))

    def _noise(self, b: int, device) -> tuple[Tensor, Tensor]:
        cfg = self.config
        a = torch.randn(b, cfg.chunk_size, self.action_dim, device=device)
        z = torch.randn(b, self.model.num_scene_frames, cfg.n_prior_slots, self.model.hidden_size, device=device)
        return a * cfg.inference.action_noise_scale, z * cfg.memory.scene_noise_scale

    def reseed_training_noise(self, seed: int) -> None:
        """Restart the stream of training τ and noises (tests, reproducible experiments)."""
        self._train_noise = SampleNoise(seed)

    def _draw_training_noise(self, batch: dict, b: int, device, scene_frames: int, shift_views: int = 0,
                             key_frames: bool = False, lost_views: int = 0):
        """τ's uniform, action and scene noises, (with `shift_views`) (B, V, 2) normals for random shifts,
        (with `key_frames`) each row's sampled key-frame offsets (B, K) and (with `lost_views`) (B, V) uniforms
        for view blanking; None for what was not asked."""
        index = _sample_index(batch, b)
        cfg = self.config
        shapes = [(cfg.chunk_size, self.action_dim), (scene_frames, cfg.n_prior_slots, self.model.hidden_size)]
        # Optional draws come last, so the other noises are those of a run without them.
        if shift_views:
            shapes.append((shift_views, 2))
        if key_frames:
            shapes.append((cfg.chunk_size,))
        if lost_views:
            shapes.append((lost_views,))
        u, draws = self._train_noise.draw(index, device, shapes)
        a_noise, z_noise, rest = draws[0], draws[1], draws[2:]
        shift = rest.pop(0) if shift_views else None
        offsets = sampled_offsets(rest.pop(0), cfg.num_key_frames) if key_frames else None
        view_u = normal_to_uniform(rest.pop(0)) if lost_views else None
        return u, a_noise, z_noise, shift, offsets, view_u

    def _views_lost(self, batch: dict, b: int, device, carried: Tensor) -> Tensor | None:
        """(B,) rows whose call sees no view (memory.train_views_lost), among the rows whose prior was carried
        from a call that saw; one keyed draw per sample, like the training noise. None when off."""
        p = self.config.memory.train_views_lost
        if not (p and self.training):
            return None
        _, (x,) = self._train_noise.draw(_sample_index(batch, b), device, [(1,)])
        return (normal_to_uniform(x[:, 0]) < p) & carried.to(device)

    def _write_back_noise(self, batch: dict, b: int, device) -> tuple[Tensor, Tensor]:
        """The training noises a written-back scene is integrated from (warm prior, BPTT): the sample's action
        and scene noise, the scene's scaled by memory.scene_noise_scale as at inference."""
        _, a_noise, z_noise, _, _, _ = self._draw_training_noise(batch, b, device, self.model.num_scene_frames)
        return a_noise, z_noise * self.config.memory.scene_noise_scale

    def _sample(self, inp: ModelInputs, prior: Tensor, noise=None, recompute_prefix: bool = False,
                action_guidance=None, with_prefix: bool = False, prefix=None):
        b, device = inp.batch_size, inp.state.device
        a_noise, z_noise = noise if noise is not None else self._noise(b, device)
        actions, scene, prefix = self.model.sample(
            inp.images, inp.lang_tokens, inp.lang_mask, prior, inp.state, a_noise, z_noise,
            recompute_prefix=recompute_prefix, action_guidance=action_guidance, prefix=prefix,
        )
        return (actions, scene, prefix) if with_prefix else (actions, scene)

    def _rtc_guidance(self, prev_chunk_left_over, inference_delay, execution_horizon):
        if self.rtc_processor is None or not self.config.rtc_config.enabled or prev_chunk_left_over is None:
            return None
        if torch.is_inference_mode_enabled():
            raise RuntimeError(
                "Real-time-chunking guidance differentiates through the denoiser step, which torch.inference_mode() "
                "forbids: call predict_action_chunk under torch.no_grad() (as lerobot-rollout's RTC engine does), or "
                "leave prev_chunk_left_over out."
            )
        rtc = self.rtc_processor

        def guide(x, t, v_actions):
            return rtc.denoise_step(x_t=x, prev_chunk_left_over=prev_chunk_left_over,
                                    inference_delay=inference_delay or 0, time=t,
                                    original_denoise_step_partial=v_actions, execution_horizon=execution_horizon)

        return guide

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], noise=None, executed_steps: int | None = None,
                             inference_delay: int | None = None, prev_chunk_left_over: Tensor | None = None,
                             execution_horizon: int | None = None, **kwargs) -> Tensor:
        """(B, chunk_size, A) actions, and the recurrent prior advanced past the previous chunk.

        In recurrent mode the previous chunk's scene at the key frame of `executed_steps` (its actions that ran
        before this observation was taken) becomes this chunk's prior. Left out, the count is read from
        `prev_chunk_left_over` (real-time chunking: the left-over's first action is the first one not yet
        run), else taken as `n_action_steps`; see lerobot_evoscene/scene_state.py for each LeRobot path. A count
        that is not a key frame takes the nearest one, or with sampled key frames the scene denoised at that
        count (lerobot_evoscene/model/key_frame_offsets.py). With
        `config.rtc_config` set, `prev_chunk_left_over` and `inference_delay` also guide the actions (LeRobot's
        RTCProcessor, inside the joint Euler loop; the scene tokens are not guided). `reset()` starts over.
        """
        guidance = self._rtc_guidance(prev_chunk_left_over, inference_delay, execution_horizon)
        return self._plan(self._inputs(batch, training=False), noise, executed_steps, prev_chunk_left_over, guidance)

    def _plan(self, inp: ModelInputs, noise=None, executed_steps: int | None = None,
              prev_chunk_left_over: Tensor | None = None, guidance=None, checked_prefix=None) -> Tensor:
        """predict_action_chunk on parsed inputs. `checked_prefix`: re-planning's check already encoded this
        observation over the prior the chunk starts from (the scene predicted for this step), so the chunk
        reuses it rather than running the VLM prefix a second time."""
        ticket = self._scene_state.begin(inp.batch_size, executed_steps, prev_chunk_left_over)
        recurrent = self.config.prior_mode == "recurrent"
        prior = ticket.prior if recurrent and ticket.prior is not None else \
            self.model.first_chunk_prior(inp.batch_size)
        if self.config.inference.donor_view:
            # A copy, so the caller's parsed inputs keep the true views.
            inp = dataclasses.replace(inp, images=with_donor_view(inp.images, self.image_keys, self.config.inference.donor_view))
            checked_prefix = None  # the check saw the true views
        if self.config.inference.prior_source == "donor" and ticket.prior is not None:
            prior = donor_prior(prior)
            checked_prefix = None  # and the own prior
        noise = noise if noise is not None else self._noise(inp.batch_size, inp.state.device)
        actions, scene, prefix = self._sample(inp, prior, noise, action_guidance=guidance, with_prefix=True,
                                              prefix=checked_prefix)
        if recurrent and self.config.memory.one_step_write_back and self.model.num_scene_frames:
            scene = self.model.sample_scene(prefix, inp.state, noise[1], num_steps=1)
        self._scene_state.commit(ticket, self.model.carry(prior, scene, prefix.blind) if recurrent else None, actions,
                                 self._rescene(prefix, inp.state, noise[1], prior) if recurrent else None)
        carried = recurrent and ticket.prior is not None
        self.last_chunk_info = {"prior_mismatch": prior_mismatch(prefix.s_p, prior) if carried else None,
                                "executed_steps": ticket.executed_steps, "s_p": prefix.s_p}
        if carried:
            logger.debug("prior mismatch per row: %s", self.last_chunk_info["prior_mismatch"].tolist())
        return actions

    def _rescene(self, prefix, state: Tensor, scene_noise: Tensor, prior: Tensor | None):
        """With sampled key frames: executed count -> this chunk's scene after it, from a scene-only pass over
        the chunk's kept prefix at offsets holding that count (the joint pass has only key_frame_offsets).
        None with fixed key frames, which take the nearest one. The pass starts from the chunk's own scene
        noise: it draws nothing, so the noise stream of later chunks is the same whether it runs or not."""
        if self.model.scene_offset_embed is None:
            return None
        cfg = self.config

        @torch.no_grad()
        def scene_after(executed: int) -> Tensor:
            offsets = offsets_ending_at(executed, cfg.num_key_frames, cfg.chunk_size)
            steps = 1 if cfg.memory.one_step_write_back else None
            scene = self.model.sample_scene(prefix, state, scene_noise, offsets, num_steps=steps)[:, offsets.index(executed)]
            return self.model.carry(prior, scene, prefix.blind)

        return scene_after

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], noise=None, **kwargs) -> Tensor:
        inp = self._inputs(batch, training=False)
        checked = self._check_observation(inp) if self._queue and self._replanner.due() else None
        if not self._queue or checked is not None:
            # The queue ran dry (n_action_steps actions ran), or re-planning cut it after `executed` of them.
            executed = self._replanner.executed if checked is not None else self.config.n_action_steps
            self._queue.clear()
            actions = self._plan(inp, noise=noise, executed_steps=executed, checked_prefix=checked)
            self._queue.extend(actions[:, : self.config.n_action_steps].transpose(0, 1))
            self._replanner.planned()
        else:
            self._scene_state.check_batch_size(inp.batch_size)
        self._replanner.popped()
        return self._queue.popleft()

    def _check_observation(self, inp: ModelInputs):
        """Early re-planning's check (lerobot_evoscene/replanning.py): the observation corrects the scene the
        running chunk predicted for this step. When it moved it past `inference.replan_mismatch`, the prefix it encoded
        (the new chunk's own, since that chunk starts from this predicted scene); else None."""
        if self.config.prior_mode != "recurrent":
            return None
        predicted = self._scene_state.peek_prior(self._replanner.executed)
        if predicted is None:
            return None
        prefix = self.model.encode_prefix(inp.images, inp.lang_tokens, inp.lang_mask, predicted)
        if not self._replanner.should_replan(prefix.s_p, predicted):
            return None
        logger.info("re-planning after %d of %d actions: prior mismatch %.3f > %.3f", self._replanner.executed,
                    self.config.n_action_steps, float(self._replanner.last_mismatch.max()), self._replanner.threshold)
        return prefix

    # --- training ----------------------------------------------------------------------------------
    def _frame_keys(self, batch: dict | None, b: int) -> tuple[Tensor, Tensor]:
        """(B,) global frame and episode indices of the rows; the stored prior is kept under them."""
        index, episode = (batch or {}).get("index"), (batch or {}).get("episode_index")
        if not (torch.is_tensor(index) and torch.is_tensor(episode) and index.numel() == episode.numel() == b):
            raise EvoSceneInputError(
                "train_prior_mode=\"stored\" keys each row's prior by its dataset `index` and `episode_index`, "
                "which this batch lacks; train on a LeRobotDataset (its items carry both) or use another "
                "train_prior_mode."
            )
        return index.reshape(-1), episode.reshape(-1)

    def _training_prior(self, inp: ModelInputs, batch: dict | None = None,
                        frame_keys: tuple[Tensor, Tensor] | None = None) -> tuple[Tensor, dict, Tensor]:
        """The prior a training chunk starts from, its logs, and (B,) the rows whose prior was carried from an
        earlier call rather than cold; `frame_keys`: the stored mode's (index, episode), if read."""
        b = inp.batch_size
        cold = self.model.first_chunk_prior(b)
        none = torch.zeros(b, dtype=torch.bool, device=inp.state.device)
        if self.config.train_prior_mode == "stored":
            index, episode = frame_keys if frame_keys is not None else self._frame_keys(batch, b)
            prior, hit = self._prior_store.lookup(index, episode, self.config.warm_prior_period, cold)
            return prior, {"stored_prior": hit.float().mean().item()}, hit.to(none.device)
        if self.config.train_prior_mode != "warm" or inp.prev_images is None:
            return cold, {}, none
        # Warm prior: run the deployed path (no grad) on frame t-P; the first chunk of an episode stays cold.
        prev = ModelInputs(images=inp.prev_images, state=inp.prev_state, lang_tokens=inp.lang_tokens,
                           lang_mask=inp.lang_mask)
        noise = self._write_back_noise(batch or {}, b, inp.state.device)
        with torch.no_grad():
            _, scene, prefix = self._sample(prev, cold, noise=noise, with_prefix=True)
        warm = self.model.carry(cold, scene[:, self.handed_on_key_frame], prefix.blind)
        return torch.where(inp.prev_is_pad[:, None, None], cold, warm), {}, ~inp.prev_is_pad.to(none.device)

    def forward(self, batch: dict[str, Tensor], reduction: str = "mean") -> tuple[Tensor, dict]:
        if self.config.train_prior_mode == "bptt":
            per_sample, logs = self.unrolled_loss(batch)
        else:
            inp = self._inputs(batch, training=True)
            stored = self.config.train_prior_mode == "stored"
            keys = self._frame_keys(batch, inp.batch_size) if stored else None
            prior, prior_logs, carried = self._training_prior(inp, batch, keys)
            views_lost = self._views_lost(batch, inp.batch_size, inp.state.device, carried)
            per_sample, logs, _, z0 = self.chunk_loss(batch, inp, prior, views_lost)
            logs.update(prior_logs)
            if stored and self.training:
                # What this chunk hands on after P actions: its scene target at that key frame.
                self._prior_store.write(*keys, z0[:, self.handed_on_key_frame])
        logs["loss"] = per_sample.mean().item()
        if reduction == "none":
            return per_sample, logs
        return per_sample.mean(), logs

    def unrolled_loss(self, batch: dict) -> tuple[Tensor, dict]:
        """train_prior_mode="bptt" (lerobot_evoscene/memory/truncated_bptt.py): (B,) loss averaged over each sample's
        calls inside its episode, each call starting from the previous call's write-back with its graph; the
        first from the scene the previous unroll of that episode handed on (cold at the episode start)."""
        cfg = self.config
        calls = split_calls(batch, cfg)
        inp = self._inputs(calls[0][0], training=True)
        b = inp.batch_size
        index, episode = self._frame_keys(calls[0][0], b)
        prior, hit = self._prior_store.lookup(index, episode, cfg.warm_prior_period, self.model.first_chunk_prior(b))
        total = weight = 0.0
        logs: dict[str, float] = {}
        # Rows whose calls after the first see no view: what they act on past the first call is what it carried.
        later_lost = self._views_lost(calls[0][0], b, inp.state.device, torch.ones(b, dtype=torch.bool))
        hold = cfg.memory.hold_prior_when_blind
        seen = None  # per row, the frame of the last call that saw: what a held prior was written from
        seen_keypoints = None  # and that call's keypoints (lost-view recall)
        for i, (call, valid) in enumerate(calls):
            if i:
                inp = self._inputs(call, training=True)
            per_sample, call_logs, prefix, _ = self.chunk_loss(call, inp, prior, later_lost if i else None,
                                                               recall_index=seen if hold else None,
                                                               seen_keypoints=seen_keypoints)
            if hold:
                blind = prefix.blind.to(call["index"].device)
                seen = call["index"] if seen is None else torch.where(blind, seen, call["index"])
            if cfg.memory.lost_view_recall_weight:
                seen_keypoints = last_seen(prefix, seen_keypoints)
            keep = valid.to(per_sample.device, per_sample.dtype)  # calls past the episode end carry no loss
            total, weight = total + per_sample * keep, weight + keep
            for k, v in call_logs.items():
                logs[k] = logs.get(k, 0.0) + v / len(calls)
            last = i == len(calls) - 1
            with torch.no_grad() if last else contextlib.nullcontext():  # the last write-back only feeds the store
                handed = write_back(self.model, prefix, inp.state, self._write_back_noise(call, b, inp.state.device),
                                    prior, self.handed_on_key_frame)
            if self.training:
                self._prior_store.write(call["index"][valid], episode[valid], handed[valid])
            prior = handed
        logs["stored_prior"] = hit.float().mean().item()
        logs["bptt_calls"] = float(sum(valid.float() for _, valid in calls).mean().item())  # calls in the episode
        return total / torch.where(weight > 0, weight, torch.ones_like(weight)), logs  # all-padded samples: 0

    @property
    def handed_on_key_frame(self) -> int:
        """Key frame of the scene a chunk hands to the next control call, P = n_action_steps actions later."""
        return self._scene_state.key_frame_index(self.config.warm_prior_period)

    def chunk_loss(self, batch: dict, inp: ModelInputs, prior: Tensor | None, views_lost: Tensor | None = None,
                   recall_index: Tensor | None = None, seen_keypoints: Tensor | None = None):
        """One control call's training loss from `prior`: the per-sample (B,) loss, its logs, the prefix pass (a
        write-back that keeps its graph starts from it) and the scene target z_0 (B, K, N_prior, D).
        `views_lost` (B,) bool: rows whose call sees no view (memory/lost_views.py). `recall_index` (B,): with
        memory.hold_prior_when_blind, the frame each row's prior was last written from by a call that saw; a
        blind row's cue recall target is that frame's, the view its held prior can restore. `seen_keypoints`
        (B, V·K·F): the keypoints of the unroll's last call that saw, lost-view recall's target on a blind call."""
        cfg = self.config
        b, device = inp.batch_size, inp.state.device
        pad = cfg.scratch.random_shift_px
        sampled = cfg.key_frame_sampling == "sampled"
        dropout = cfg.memory.train_view_dropout if self.training else 0.0
        u, a_noise, z_noise, shift, offsets, view_u = self._draw_training_noise(
            batch, b, device, self.model.num_scene_frames, shift_views=len(inp.images) if pad else 0,
            key_frames=sampled, lost_views=len(inp.images) if dropout else 0)
        images = random_shift(inp.images, pad, shift_offsets(shift, pad)) if pad else inp.images
        lost = None
        if dropout or views_lost is not None:
            lost = lost_view_mask(view_u if view_u is not None else torch.ones(b, len(images), device=device),
                                  dropout, views_lost)
        blanked = lost is not None and bool(lost.any())
        prefix = self.model.encode_prefix(blank_views(images, lost) if blanked else images, inp.lang_tokens,
                                          inp.lang_mask, prior)
        s_p = prefix.s_p

        ctx = None
        if len(self.loss_hooks):
            from lerobot_evoscene.supervision.hooks import LossContext

            ctx = LossContext(
                config=cfg, batch=batch, s_p=s_p, s_obs=prefix.s_obs, image_hidden=prefix.image_hidden,
                state=inp.state, actions=inp.actions, action_is_pad=inp.action_is_pad, hooks=dict(self.loss_hooks),
                key_frame_offsets=offsets,
            )
            for hook in self.loss_hooks.values():
                hook.prepare(ctx)

        if ctx is not None and ctx.scene_prediction is not None:
            scene_future = ctx.scene_prediction  # Scene Predictor's ŝ_{t+k_1..k_K}
        else:
            # Without a Scene Predictor hook the target is the current scene at every key frame.
            scene_future = s_p[:, None].expand(-1, self.model.num_scene_frames, -1, -1)
        if blanked:  # a blanked call's scene target comes from the frames as recorded, not from its prefix
            rows = lost.any(dim=1).nonzero().squeeze(1)  # only the blanked rows pay for the second pass
            with torch.no_grad():
                clean = self.model.encode_prefix([im[rows] for im in images], inp.lang_tokens[rows],
                                                 inp.lang_mask[rows], None if prior is None else prior[rows]).s_p
                if ctx is not None and ctx.scene_prediction is not None:
                    clean = self.loss_hooks["pred"].predictor(inp.state[rows], clean, inp.actions[rows],
                                                              inp.action_is_pad[rows],
                                                              None if offsets is None else offsets[rows])
                else:
                    clean = clean[:, None].expand(-1, self.model.num_scene_frames, -1, -1)
            scene_future = scene_future.index_copy(0, rows, clean.to(scene_future.dtype))
            logs_blanked = {"views_blanked": lost.float().mean().item()}
        else:
            logs_blanked = {}
        z0 = standardize(scene_future.float()).detach()  # stop-gradient through the scene target
        if not self.model.num_scene_frames:  # no scene tokens (and maybe no prior slots): an empty scene block
            z0 = z_noise.new_zeros(z_noise.shape)

        tau = time_from_uniform(u, cfg.time_sampling)
        actions = inp.actions.float()
        v_a, v_z = self.model.velocity(prefix, inp.state, interpolate(z0, z_noise, tau),
                                       interpolate(actions, a_noise, tau), tau, offsets)
        keep = (~inp.action_is_pad).float()[..., None]
        act_err = (v_a - velocity_target(actions, a_noise)) ** 2 * keep
        act_fm = act_err.sum(dim=(1, 2)) / (keep.sum(dim=(1, 2)) * self.action_dim).clamp(min=1)
        if self.model.num_scene_frames:
            scene_fm = ((v_z - velocity_target(z0, z_noise)) ** 2).mean(dim=(1, 2, 3))
        else:
            scene_fm = torch.zeros_like(act_fm)
        per_sample = act_fm + cfg.lambda_scene_fm * scene_fm
        logs = {"act_fm": act_fm.mean().item(), "scene_fm": scene_fm.mean().item(), **logs_blanked}

        if ctx is not None:
            ctx.tau, ctx.scene_target, ctx.scene_velocity, ctx.action_velocity = tau, z0, v_z, v_a
            for name, hook in self.loss_hooks.items():
                term = hook(ctx)
                per_sample = per_sample + hook.weight * (term if term.ndim else term.expand(b))
                logs[name] = term.mean().item()
        if cfg.memory.cue_recall_weight and self.training:
            from lerobot_evoscene.memory.cue_recall import cue_recall_loss

            if self._cue_recall is None:
                raise EvoSceneInputError(
                    f"`memory.cue_recall_weight`={cfg.memory.cue_recall_weight} trains against the dataset's lit keypoint "
                    "features, but the policy was built without its metadata; lerobot-train passes it "
                    "(make_policy(cfg, ds_meta=...)). To train without, set memory.cue_recall_weight=0."
                )
            index = batch["index"].reshape(-1)
            if recall_index is not None:
                index = torch.where(prefix.blind.to(index.device), recall_index.reshape(-1).to(index), index)
            recall = cue_recall_loss(self.model, prefix, self._cue_recall.lookup(index))
            per_sample = per_sample + cfg.memory.cue_recall_weight * recall
            logs["cue_recall"] = recall.mean().item()
        if cfg.memory.lost_view_recall_weight and self.training:
            recall = lost_view_recall_loss(self.model, prefix, seen_keypoints)
            per_sample = per_sample + cfg.memory.lost_view_recall_weight * recall
            logs["lost_view_recall"] = recall.mean().item()
        return per_sample, logs, prefix, z0

    # --- checkpoints -------------------------------------------------------------------------------
    @classmethod
    def from_pretrained(cls, *args, **kwargs):
        """LeRobot's from_pretrained; the checkpoint's weights replace any initialisation, so a LingBot-VLA folder
        named by its config is not read."""
        token = _RELOADING_CHECKPOINT.set(True)
        try:
            return super().from_pretrained(*args, **kwargs)
        finally:
            _RELOADING_CHECKPOINT.reset(token)

    def _save_pretrained(self, save_directory: Path, state_dict=None) -> None:
        # LeRobot's own save, with what the weights were trained with in the file's metadata
        # (checkpoint_checks.py): save_model / save_torch_state_dict as PreTrainedPolicy calls them.
        self.config._save_pretrained(save_directory)
        metadata = trained_with(self.config)
        if state_dict is None:
            model = self.module if hasattr(self, "module") else self
            save_model(model, str(Path(save_directory) / SAFETENSORS_SINGLE_FILE), metadata=metadata)
        else:  # a pre-gathered (e.g. FSDP full) state dict, kept in one file
            total = sum(t.numel() * t.element_size() for t in state_dict.values())
            save_torch_state_dict(state_dict, str(save_directory), metadata=metadata, max_shard_size=max(total, 1))
        if self.training:  # a training checkpoint (lerobot-train saves in train mode; exports are in eval mode)
            save_file(self._train_noise.state_dict(), str(Path(save_directory) / TRAIN_NOISE_FILE))
            if self.config.train_prior_mode in STORED_PRIOR_MODES:
                save_file(self._prior_store.state_dict(), str(Path(save_directory) / STORE_FILE))
        # The tokenizer travels with the checkpoint so the folder is self-contained.
        name = resolve_tokenizer_name(self.config.tokenizer_name, self.config.pretrained_backbone_path)
        try:
            load_tokenizer(name).save_pretrained(str(Path(save_directory) / "tokenizer"))
        except ValueError as e:
            logger.warning("Tokenizer not saved with the checkpoint: %s", e)

    @classmethod
    def _load_as_safetensor(cls, model: "EvoScenePolicy", model_file: str, map_location: str, strict: bool):
        """Load weights; missing policy weights are an error, training-only weights absent from the model are
        left out with a log line. Never falls back to random weights."""
        try:
            with safe_open(model_file, framework="pt") as f:
                check_trained_with(model.config, f.metadata(), model_file)
            saved = load_file(model_file, device="cpu")
        except SafetensorError as e:
            raise EvoSceneCheckpointError(
                f"{model_file} cannot be read ({e}): the file is damaged, e.g. cut short by a full disk or an "
                "interrupted copy or download. Copy it again from where it was trained or pushed."
            ) from e
        own = model.state_dict()
        missing = [k for k in own if k not in saved]
        unexpected = [k for k in saved if k not in own]
        left_out = [k for k in unexpected if k.startswith(TRAINING_ONLY_PREFIXES)]
        foreign = [k for k in unexpected if k not in left_out]
        fixed_init = [k for k in missing if k.startswith(FIXED_INIT_PREFIXES)]
        missing_deploy = [k for k in missing if not k.startswith(TRAINING_ONLY_PREFIXES + FIXED_INIT_PREFIXES)]
        mismatched = [k for k in own if k in saved and own[k].shape != saved[k].shape]
        if missing_deploy or foreign or mismatched:
            raise EvoSceneCheckpointError(
                f"Checkpoint {model_file} does not match the policy built from its config: "
                f"{len(missing_deploy)} missing (e.g. {missing_deploy[:3]}), {len(foreign)} unknown "
                f"(e.g. {foreign[:3]}), {len(mismatched)} with other shapes (e.g. {mismatched[:3]}). "
                "Load it with the config.json saved beside it, or retrain; refusing to use random weights."
            )
        missing_hooks = [k for k in missing if k.startswith(TRAINING_ONLY_PREFIXES)]
        if missing_hooks:
            logger.warning("Training-only heads not in the checkpoint, freshly initialised: %d tensors "
                           "(e.g. %s)", len(missing_hooks), missing_hooks[:3])
        for prefix, message in FIXED_INIT_MODULES.items():
            if any(k.startswith(prefix) for k in fixed_init):
                logger.warning(message.format(keep=PRIOR_CARRY_INIT_KEEP))
        if left_out:
            heads = sorted({k.split(".")[1] for k in left_out})
            logger.info("Left out training-only heads %s (%d tensors): not used at deployment.", heads,
                        len(left_out))
        model.load_state_dict({k: v for k, v in saved.items() if k in own}, strict=False)
        noise_file = Path(model_file).parent / TRAIN_NOISE_FILE
        if noise_file.is_file():
            model._train_noise.load_state_dict(load_file(str(noise_file)))
        elif (noise_file.parent.parent / TRAINING_STATE_DIR).is_dir():  # a lerobot-train checkpoint, as --resume loads
            logger.warning("%s is missing from this training checkpoint: a run resumed from it draws new flow-matching "
                           "noise from here on, so its losses will not repeat the uninterrupted run's (the weights, "
                           "optimizer and data order are intact). Restore the file to resume loss-exact.", noise_file)
        store_file = Path(model_file).parent / STORE_FILE
        if store_file.is_file() and model.config.train_prior_mode in STORED_PRIOR_MODES:
            model._prior_store.load_state_dict(load_file(str(store_file)))
        return model
