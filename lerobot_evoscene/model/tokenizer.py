"""Tokenizers: the backbone's own when pretrained weights are given, else a byte-level one built in code.

The byte-level tokenizer needs no download and is identical on every machine, so a checkpoint that names it
reloads exactly; it is also written next to the checkpoint as ordinary tokenizer files.
"""

from __future__ import annotations

from pathlib import Path

BYTE_TOKENIZER_NAME = "evoscene/byte-level"
_SPECIALS = ["<pad>", "<eos>", "<unk>"]


def build_byte_tokenizer():
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    alphabet = sorted(pre_tokenizers.ByteLevel.alphabet())
    vocab = {tok: i for i, tok in enumerate(_SPECIALS + alphabet)}
    core = Tokenizer(models.BPE(vocab=vocab, merges=[], unk_token="<unk>"))
    core.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False)
    core.decoder = decoders.ByteLevel()
    return PreTrainedTokenizerFast(tokenizer_object=core, pad_token="<pad>", eos_token="<eos>", unk_token="<unk>")


def byte_tokenizer_vocab_size() -> int:
    return len(_SPECIALS) + 256


def resolve_tokenizer_name(tokenizer_name: str | None, pretrained_backbone_path: str | None) -> str:
    if tokenizer_name:
        return tokenizer_name
    return pretrained_backbone_path or BYTE_TOKENIZER_NAME


def load_tokenizer(name_or_path: str):
    if name_or_path == BYTE_TOKENIZER_NAME:
        return build_byte_tokenizer()
    from transformers import AutoTokenizer

    local = Path(name_or_path).expanduser()
    try:
        return AutoTokenizer.from_pretrained(str(local) if local.exists() else name_or_path)
    except OSError as e:
        raise ValueError(
            f"Could not load tokenizer {name_or_path!r}: {e}. Give a local folder with tokenizer files, or "
            f"use tokenizer_name={BYTE_TOKENIZER_NAME!r} for the built-in byte-level tokenizer."
        ) from e
