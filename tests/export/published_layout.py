"""A directory laid out like the published OpenGVLab/InternVL2-1B download, for tests and real-size checks.

    python tests/export/published_layout.py DIR [--preset tiny|internvl2-1b] [--seed 0]

What the download holds (docs/model.md, "Bring your own checkpoint"): config.json (the published one,
tests/data, with the preset's numbers put in), one bf16 model.safetensors with the original key names and
Qwen2 + InternVL2's 151,655-row vocabulary, Qwen2's slow-tokenizer files (vocab.json, merges.txt,
added_tokens.json, tokenizer_config.json, special_tokens_map.json), generation_config.json, and the Python
files of its remote code, here placeholders: the exporter never runs them. No tokenizer.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from pathlib import Path

import torch
from linkvla.core.shipped import TINY_TOKENIZER
from linkvla.export import LinkVLA, init_weights, preset
from linkvla.export.checkpoint import to_internvl_state
from linkvla.export.config import LinkVLAConfig
from linkvla.export.qwen2_tokenizer import INTERNVL2_ADDED, QWEN2_SPECIAL, qwen2_vocabulary, tokenizer_config
from safetensors.torch import save_file

PUBLISHED_CONFIG = Path(__file__).resolve().parents[1] / "data" / "internvl2-1b-config.json"
QWEN2_INTERNVL2_VOCAB = 151_655  # Qwen2's 151,643 ranks + 3 chat tokens + InternVL2's 9 (docs/facts.md)
REMOTE_CODE = ("configuration_intern_vit.py", "configuration_internvl_chat.py", "conversation.py",
               "modeling_intern_vit.py", "modeling_internvl_chat.py")
TOKENIZER_FILES = ("vocab.json", "merges.txt", "added_tokens.json", "tokenizer_config.json", "special_tokens_map.json")


def published_config(cfg: LinkVLAConfig) -> dict:
    """The published config.json with `cfg`'s dimensions put in."""
    d = json.loads(PUBLISHED_CONFIG.read_text())
    d["force_image_size"] = cfg.vision.image_size
    d["vision_config"].update(image_size=cfg.vision.image_size, hidden_size=cfg.vision.hidden,
                              num_hidden_layers=cfg.vision.layers, num_attention_heads=cfg.vision.heads,
                              intermediate_size=cfg.vision.mlp)
    d["llm_config"].update(hidden_size=cfg.language.hidden, num_hidden_layers=cfg.language.layers,
                           num_attention_heads=cfg.language.heads, num_key_value_heads=cfg.language.kv_heads,
                           intermediate_size=cfg.language.intermediate, vocab_size=cfg.language.text_vocab)
    return d


def layout_config(name: str) -> LinkVLAConfig:
    """A preset's dimensions with the published vocabulary (the tiny preset's own is 512 tokens)."""
    cfg = preset(name)
    return dataclasses.replace(cfg, language=dataclasses.replace(cfg.language, text_vocab=QWEN2_INTERNVL2_VOCAB))


def write_tokenizer_files(directory: Path, vocabulary: Path | None = None) -> None:
    """Qwen2's slow-tokenizer files with InternVL2's added tokens; vocabulary: a folder with vocab.json and
    merges.txt made before (qwen2_vocabulary), to skip converting the ranks again."""
    added = {**QWEN2_SPECIAL, **INTERNVL2_ADDED}
    if vocabulary is None:
        qwen2_vocabulary(directory)
    else:
        for f in ("vocab.json", "merges.txt"):
            shutil.copyfile(vocabulary / f, directory / f)
    (directory / "added_tokens.json").write_text(json.dumps(added, indent=2) + "\n")
    (directory / "tokenizer_config.json").write_text(json.dumps(tokenizer_config(added), indent=2) + "\n")
    token = {"lstrip": False, "normalized": False, "rstrip": False, "single_word": False}
    (directory / "special_tokens_map.json").write_text(json.dumps({
        "additional_special_tokens": list(INTERNVL2_ADDED), "eos_token": {"content": "<|im_end|>", **token},
        "pad_token": {"content": "<|endoftext|>", **token}}, indent=2) + "\n")


def write_published_layout(directory: Path, model: LinkVLA, vocabulary: Path | None = None) -> Path:
    """`model`'s base weights (no action rows, as a base checkpoint has none) in the published layout."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "config.json").write_text(json.dumps(published_config(model.cfg), indent=2) + "\n")
    save_file(to_internvl_state(model, dtype=torch.bfloat16), str(directory / "model.safetensors"), metadata={"format": "pt"})
    write_tokenizer_files(directory, vocabulary)
    (directory / "generation_config.json").write_text(json.dumps({"_from_model_config": True, "eos_token_id": 151645}) + "\n")
    for name in REMOTE_CODE:
        (directory / name).write_text("# placeholder for the checkpoint's remote code; linkvla-export never runs it\n")
    return directory


def write_internvl_dir(path: Path, state: dict, shards: int = 1, tokenizer: Path = TINY_TOKENIZER) -> Path:
    """An InternVL-format directory of any state dict (InternVL key names) at the tiny preset's dimensions,
    in `shards` safetensors files, with a tokenizer.json (the tiny preset's by default)."""
    path.mkdir(parents=True, exist_ok=True)
    (path / "config.json").write_text(json.dumps(published_config(preset("tiny"))))
    keys = sorted(state)
    for s in range(shards):
        save_file({k: state[k] for k in keys[s::shards]}, str(path / f"model-{s + 1:05d}-of-{shards:05d}.safetensors"))
    shutil.copyfile(tokenizer, path / "tokenizer.json")
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("directory", type=Path)
    p.add_argument("--preset", default="tiny", choices=("tiny", "internvl2-1b"))
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    model = init_weights(LinkVLA(layout_config(args.preset)), seed=args.seed).eval()
    write_published_layout(args.directory, model)
    print(f"wrote {args.directory}: {', '.join(sorted(f.name for f in args.directory.iterdir()))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
