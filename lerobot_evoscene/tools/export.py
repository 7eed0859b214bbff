"""Export a deployment checkpoint: the policy without its training-only heads, as a hub-style folder.

    python -m lerobot_evoscene.tools.export SRC DST [--push-to-hub REPO_ID]

SRC is a `pretrained_model/` folder written by lerobot-train (or any save_pretrained folder). DST gets
config.json (loss_hooks emptied), model.safetensors (deployed weights only), the processor files, the
tokenizer and a model card. The log says which heads were left out.
"""

from __future__ import annotations

import argparse
import logging
import shutil
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig

logger = logging.getLogger(__name__)

PROCESSOR_GLOBS = ("policy_preprocessor*", "policy_postprocessor*")


def deployment_config(src: Path) -> PreTrainedConfig:
    config = PreTrainedConfig.from_pretrained(str(src))
    if config.type != "evoscene":
        raise ValueError(f"{src} holds a `{config.type}` policy; the export is for evoscene checkpoints.")
    config.loss_hooks = []
    config.train_prior_mode = "cold"  # training-time only; deployment always starts an episode cold
    return config


def export_deployment(src: str | Path, dst: str | Path, overwrite: bool = False, card_extra: str = "") -> Path:
    from lerobot_evoscene.modeling_evoscene import EvoScenePolicy

    src, dst = Path(src), Path(dst)
    if not (src / "model.safetensors").is_file() or not (src / "config.json").is_file():
        raise FileNotFoundError(
            f"{src} is not a checkpoint folder (needs config.json and model.safetensors); point at "
            "<output_dir>/checkpoints/<step>/pretrained_model."
        )
    if dst.exists():
        if not overwrite:
            raise FileExistsError(f"{dst} already exists; pass --overwrite to replace it.")
        shutil.rmtree(dst)
    config = deployment_config(src)
    config.device = "cpu"
    policy = EvoScenePolicy.from_pretrained(str(src), config=config)
    policy.save_pretrained(dst)
    for pattern in PROCESSOR_GLOBS:
        for f in src.glob(pattern):
            shutil.copy2(f, dst / f.name)
    n_params = sum(p.numel() for p in policy.parameters())
    (dst / "README.md").write_text(model_card(config, n_params, card_extra))
    logger.info("Deployment checkpoint written to %s", dst)
    return dst


def model_card(config, n_params: int, extra: str = "") -> str:
    views = ", ".join(config.image_keys)
    return f"""---
library_name: lerobot
tags: [lerobot, robotics, evoscene, vla]
---
# EvoScene-VLA deployment checkpoint

A `lerobot_policy_evoscene` policy (`--policy.type=evoscene`) without its training-only heads.

- Cameras: {views}
- Chunk size {config.chunk_size}, executed steps per chunk {config.n_action_steps}, key frames {config.key_frame_offsets}
- Scene slots: {config.n_obs_slots} per view, {config.n_prior_slots} prior slots; prior mode `{config.prior_mode}`
- Backbone: {config.pretrained_backbone_path or 'random-init Qwen2.5-VL (tiny preset)'}; {n_params / 1e6:.2f} M parameters

Load it with `EvoScenePolicy.from_pretrained(<this folder>)`, or evaluate with
`lerobot-eval --policy.path=<this folder> --env.type=...`.
{extra}
"""


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("src", type=Path)
    parser.add_argument("dst", type=Path)
    parser.add_argument("--overwrite", action="store_true")
    parser.add_argument("--push-to-hub", metavar="REPO_ID", default=None)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    out = export_deployment(args.src, args.dst, overwrite=args.overwrite)
    print(f"deployment checkpoint: {out}")
    if args.push_to_hub:
        from huggingface_hub import HfApi

        HfApi().upload_folder(folder_path=str(out), repo_id=args.push_to_hub, repo_type="model")
        print(f"pushed to {args.push_to_hub}")


if __name__ == "__main__":
    main()
