"""Checkpoints: import a local InternVL2-format directory; save and load the toolkit's own format.

InternVL2 directory: config.json (`internvl_chat`), *.safetensors with the original key names (bf16),
tokenizer.json. LoRA adapters (PEFT naming, as InternVL's wrap_llm_lora / wrap_backbone_lora leave them)
are merged into the base weights. The vocabulary is extended with the action and goal tokens.

Toolkit directory: model.safetensors (our parameter names, float32), linkvla.json (format, version,
config), tokenizer.json.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

import linkvla

from .config import ActionConfig, LinkVLAConfig
from .keymap import GLOBAL_KEYS, HEAD_ACTION, internvl_key_map
from .model import LinkVLA

CHECKPOINT_FORMAT = "linkvla-edge-checkpoint"
CHECKPOINT_VERSION = 1
NEW_ROW_SEED = 0  # seeds the rows added for the action and goal tokens


class CheckpointError(ValueError):
    """A checkpoint directory does not hold what the model needs; the message lists what differs."""


# ---- reading ----------------------------------------------------------------------------------------
def read_safetensors(directory: Path) -> dict[str, torch.Tensor]:
    files = sorted(directory.glob("*.safetensors"))
    if not files:
        raise CheckpointError(f"no *.safetensors files in {directory}; export the checkpoint with safe_serialization=True")
    state: dict[str, torch.Tensor] = {}
    for f in files:
        part = load_file(str(f))
        dup = state.keys() & part.keys()
        if dup:
            raise CheckpointError(f"{f.name} repeats keys of another shard: {sorted(dup)[:5]}")
        state.update(part)
    return state


_LORA = re.compile(r"^(?P<base>.+)\.lora_(?P<ab>[AB])(?:\.default)?\.weight$")


def merge_lora(state: dict[str, torch.Tensor], alpha_over_rank: float = 2.0) -> dict[str, torch.Tensor]:
    """Fold PEFT LoRA pairs into their base weights: W <- W + (alpha / r) B A.

    alpha_over_rank = 2: InternVL's wrap_llm_lora / wrap_backbone_lora set lora_alpha = 2 * r
    (LinkVLA: rank 32, alpha 64). PEFT's wrapper prefixes (`base_model.model.`, `.base_layer`) are removed.
    """
    def plain(key: str) -> str:
        return key.replace("base_model.model.", "").replace(".base_layer.", ".")

    out: dict[str, torch.Tensor] = {}
    pairs: dict[str, dict[str, torch.Tensor]] = {}
    for key, value in state.items():
        m = _LORA.match(key)
        if m:
            pairs.setdefault(plain(m["base"]) + ".weight", {})[m["ab"]] = value
        else:
            out[plain(key)] = value
    for weight_key, ab in sorted(pairs.items()):
        if set(ab) != {"A", "B"} or weight_key not in out:
            raise CheckpointError(f"incomplete LoRA adapter for {weight_key}: has {sorted(ab)}, base present: {weight_key in out}")
        a, b = ab["A"].float(), ab["B"].float()  # (r, in), (out, r)
        w = out[weight_key]
        out[weight_key] = (w.float() + alpha_over_rank * (b @ a)).to(w.dtype)
    return out


def _draw_rows(base: torch.Tensor, rows: int, seed: int) -> torch.Tensor:
    """`rows` new rows from a diagonal Gaussian fitted to the existing rows (per-dimension mean and std).

    New tokens then start with the statistics of real ones instead of zeros, which would give every action
    token the same logit; the seed makes the import reproducible.
    """
    base = base.float()
    noise = torch.randn(rows, base.shape[1], generator=torch.Generator().manual_seed(seed))
    return base.mean(0) + base.std(0) * noise


EMBED, LM_HEAD = GLOBAL_KEYS["embed.weight"], GLOBAL_KEYS["head_text.weight"]


def convert_internvl_state(state: dict[str, torch.Tensor], cfg: LinkVLAConfig) -> dict[str, torch.Tensor]:
    """InternVL-named tensors -> LinkVLA(cfg) state dict, float32, vocabulary extended.

    embed_tokens and lm_head may have K_text rows (a base InternVL2 checkpoint: the action and goal rows
    are drawn) or V rows (a LinkVLA checkpoint: kept). Missing, unexpected and mis-shaped keys are
    reported together in one CheckpointError.
    """
    expected = LinkVLA.parameter_shapes(cfg)
    key_map = internvl_key_map(cfg)
    assert set(key_map) | {HEAD_ACTION} == set(expected), "keymap.py and the model disagree; update the tables"
    vocab, width = expected["embed.weight"]
    text = cfg.language.text_vocab
    allowed = {ours: {expected[ours]} for ours in key_map}
    allowed["embed.weight"] = allowed["head_text.weight"] = {(text, width), (vocab, width)}
    theirs = set(key_map.values())
    missing = sorted(theirs - state.keys())
    unexpected = sorted(state.keys() - theirs)
    bad_shape = [
        f"{key}: {tuple(state[key].shape)}, expected {' or '.join(map(str, sorted(allowed[ours])))}"
        for ours, key in key_map.items()
        if key in state and tuple(state[key].shape) not in allowed[ours]
    ]
    if not (missing or unexpected or bad_shape) and state[EMBED].shape[0] != state[LM_HEAD].shape[0]:
        bad_shape.append(f"{EMBED} has {state[EMBED].shape[0]} rows but {LM_HEAD} {state[LM_HEAD].shape[0]}")
    if missing or unexpected or bad_shape:
        lines = [f"checkpoint does not match the {cfg.name} model:"]
        for title, items in (("missing", missing), ("unexpected", unexpected), ("wrong shape", bad_shape)):
            if items:
                more = " ..." if len(items) > 20 else ""
                lines.append(f"  {title} ({len(items)}): " + ", ".join(items[:20]) + more)
        raise CheckpointError("\n".join(lines))
    out = {ours: state[key].float() for ours, key in key_map.items()}
    embed, head = out["embed.weight"], out["head_text.weight"]
    if embed.shape[0] == text:  # a base checkpoint: draw the action and goal rows
        out["embed.weight"] = torch.cat([embed, _draw_rows(embed, vocab - text, NEW_ROW_SEED)])
        out[HEAD_ACTION] = _draw_rows(head, vocab - text, NEW_ROW_SEED + 1)
    else:
        out["head_text.weight"], out[HEAD_ACTION] = head[:text], head[text:]
    return out


def to_internvl_state(model: LinkVLA, dtype: torch.dtype = torch.bfloat16, text_only_vocab: bool = True) -> dict[str, torch.Tensor]:
    """LinkVLA -> InternVL-named tensors (the inverse of convert_internvl_state), for test fixtures.

    text_only_vocab drops the action and goal rows, as a base InternVL2 checkpoint has none; otherwise
    lm_head carries them as its tail.
    """
    sd = model.state_dict()
    out = {}
    for ours, theirs in internvl_key_map(model.cfg).items():
        t = sd[ours]
        if ours == "embed.weight" and text_only_vocab:
            t = t[: model.cfg.language.text_vocab]
        if ours == "head_text.weight" and not text_only_vocab:
            t = torch.cat([t, sd[HEAD_ACTION]])
        out[theirs] = t.detach().to(dtype).contiguous()
    return out


def import_internvl(directory: str | Path, action: ActionConfig | None = None, name: str | None = None) -> LinkVLA:
    """Build LinkVLA from a local InternVL2-format checkpoint directory (no hub access)."""
    directory = Path(directory)
    cfg_file = directory / "config.json"
    if not cfg_file.is_file():
        raise CheckpointError(f"{directory} has no config.json; point at an InternVL2 checkpoint directory")
    cfg = LinkVLAConfig.from_internvl(json.loads(cfg_file.read_text()), name=name or directory.name, action=action)
    state = convert_internvl_state(merge_lora(read_safetensors(directory)), cfg)
    model = LinkVLA(cfg)
    model.load_state_dict(state, strict=True)
    return model.eval()


# ---- the toolkit's own format -----------------------------------------------------------------------
def save_checkpoint(model: LinkVLA, directory: str | Path, tokenizer_file: str | Path, training: dict | None = None) -> Path:
    """The toolkit's format: linkvla.json (config, layout, and `training`: how the weights were made, if
    given), model.safetensors (float32) and a copy of the tokenizer."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    save_file({k: v.detach().float().contiguous() for k, v in model.state_dict().items()}, str(directory / "model.safetensors"))
    meta = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "toolkit_version": linkvla.__version__,
        "config": model.cfg.to_dict(),
        "layout": model.layout.to_dict(),
    }
    if training is not None:
        meta["training"] = training
    (directory / "linkvla.json").write_text(json.dumps(meta, indent=2) + "\n")
    shutil.copyfile(tokenizer_file, directory / "tokenizer.json")
    return directory


def load_checkpoint(directory: str | Path) -> LinkVLA:
    directory = Path(directory)
    meta_file = directory / "linkvla.json"
    if not meta_file.is_file():
        raise CheckpointError(
            f"{directory} has no linkvla.json; for an InternVL2 checkpoint directory use import_internvl()"
        )
    meta = json.loads(meta_file.read_text())
    if meta.get("format") != CHECKPOINT_FORMAT or meta.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{meta_file}: format {meta.get('format')!r} version {meta.get('version')!r}, this toolkit reads "
            f"{CHECKPOINT_FORMAT!r} version {CHECKPOINT_VERSION}"
        )
    model = LinkVLA(LinkVLAConfig.from_dict(meta["config"]))
    state = load_file(str(directory / "model.safetensors"))
    expected = LinkVLA.parameter_shapes(model.cfg)
    problems = sorted(set(expected) ^ set(state)) + [
        f"{k}: {tuple(state[k].shape)}, expected {s}" for k, s in expected.items() if k in state and tuple(state[k].shape) != s
    ]
    if problems:
        raise CheckpointError(f"{directory / 'model.safetensors'} does not match its linkvla.json: {problems[:20]}")
    model.load_state_dict(state, strict=True)
    return model.eval()
