"""Checkpoints: import a local InternVL2-format directory; save and load the toolkit's own format.

InternVL2 directory, as published (docs/model.md, "Bring your own checkpoint"): config.json
(`internvl_chat`), *.safetensors with the original key names (bf16), and tokenizer.json or Qwen2's
slow-tokenizer files (vocab.json + merges.txt + added tokens). LoRA adapters, in the checkpoint or as a
PEFT adapter directory, are merged into the base weights (export/lora.py). The vocabulary is extended with
the action and goal tokens.

Toolkit directory: model.safetensors (our parameter names, float32), linkvla.json (format, version,
config), tokenizer.json.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch
from linkvla.core.prompt import PromptError, SpecialIds
from safetensors import safe_open
from safetensors.torch import load_file, save_file
from tokenizers import Tokenizer

import linkvla

from .config import ActionConfig, LinkVLAConfig
from .keymap import GLOBAL_KEYS, HEAD_ACTION, internvl_key_map
from .lora import INTERNVL_LORA_SCALE, plain_key, read_adapter, split_lora
from .model import LinkVLA
from .qwen2_tokenizer import TokenizerFilesError, tokenizer_from_slow_files

CHECKPOINT_FORMAT = "linkvla-edge-checkpoint"
CHECKPOINT_VERSION = 1
NEW_ROW_SEED = 0  # seeds the rows added for the action and goal tokens


class CheckpointError(ValueError):
    """A checkpoint directory does not hold what the model needs; the message lists what differs."""


# ---- reading ----------------------------------------------------------------------------------------
INTERNVL_FILES = ("config.json", "*.safetensors", "tokenizer.json or vocab.json + merges.txt")
TOOLKIT_FILES = ("linkvla.json", "model.safetensors", "tokenizer.json")
SLOW_TOKENIZER = ("vocab.json", "merges.txt")


@dataclass(frozen=True)
class CheckpointDir:
    """What a checkpoint directory holds, found before anything is read or exported."""

    path: Path
    kind: str  # "checkpoint" (the toolkit's format) or "internvl"
    weights: tuple[Path, ...]
    tokenizer: str  # "tokenizer.json" or "vocab.json + merges.txt"


def inspect_checkpoint(directory: str | Path) -> CheckpointDir:
    """The checkpoint in `directory`, or CheckpointError naming the files looked for and the ones missing."""
    path = Path(directory)
    if not path.is_dir():
        raise CheckpointError(f"{path}: not a directory; give a checkpoint directory ({_looked_for()})")
    has = {f.name for f in path.iterdir() if f.is_file()}
    if "linkvla.json" in has:
        missing = [f for f in TOOLKIT_FILES if f not in has]
        if missing:
            raise CheckpointError(f"{path} is a toolkit checkpoint (linkvla.json) but lacks {', '.join(missing)}")
        return CheckpointDir(path, "checkpoint", (path / "model.safetensors",), "tokenizer.json")
    weights = tuple(sorted(path.glob("*.safetensors")))
    tokenizer = ("tokenizer.json" if "tokenizer.json" in has
                 else " + ".join(SLOW_TOKENIZER) if set(SLOW_TOKENIZER) <= has else None)
    missing = [what for what, ok in zip(INTERNVL_FILES, ("config.json" in has, bool(weights), tokenizer is not None), strict=True)
               if not ok]
    if missing:
        found = ", ".join(sorted(has)) or "nothing"
        raise CheckpointError(f"{path} is not a checkpoint this exporter reads: missing {'; '.join(missing)} "
                              f"(found: {found}). It looked for {_looked_for()}")
    return CheckpointDir(path, "internvl", weights, tokenizer)


def _looked_for() -> str:
    return (f"an InternVL2 directory as published: {', '.join(INTERNVL_FILES)}; or a toolkit checkpoint: "
            f"{', '.join(TOOLKIT_FILES)}")


def read_tokenizer(directory: Path) -> Tokenizer:
    """A checkpoint directory's tokenizer: its tokenizer.json, else built from Qwen2's slow-tokenizer files; checked
    for the prompt's special tokens. CheckpointError names the file that cannot be read."""
    if (directory / "tokenizer.json").is_file():
        try:
            tok = Tokenizer.from_file(str(directory / "tokenizer.json"))
        except Exception as e:  # noqa: BLE001 - `tokenizers` raises plain Exception for a file it cannot parse
            raise CheckpointError(f"{directory / 'tokenizer.json'} is not a `tokenizers` file: {e}") from None
    else:
        try:
            tok = tokenizer_from_slow_files(directory)
        except (TokenizerFilesError, json.JSONDecodeError, KeyError) as e:
            raise CheckpointError(f"{directory}: its tokenizer files cannot be read: {e}") from None
    try:
        SpecialIds.from_tokenizer(tok)
    except PromptError as e:
        raise CheckpointError(f"{directory}: {e}") from None
    return tok


def checkpoint_tokenizer(ckpt: CheckpointDir, cfg: LinkVLAConfig) -> Tokenizer:
    """The checkpoint's tokenizer (read_tokenizer), every id inside the model's text vocabulary."""
    tok = read_tokenizer(ckpt.path)
    size, text = tok.get_vocab_size(with_added_tokens=True), cfg.language.text_vocab
    if size > text:
        raise CheckpointError(f"{ckpt.path}: the tokenizer ({ckpt.tokenizer}) has {size} tokens but config.json's "
                              f"vocab_size is {text}; the tokenizer files belong to another model")
    return tok


class Tensors:
    """Checkpoint tensors by (plain) key, each read when asked for: the bf16 files are never all in memory,
    nor a float32 copy of them. LoRA pairs are folded in as their weight is read; `replaced` tensors (an
    adapter's modules_to_save) stand in for the checkpoint's."""

    def __init__(self, files: tuple[Path, ...] = (), state: dict[str, torch.Tensor] | None = None,
                 adapter: tuple[dict, dict] | None = None, lora_scale: float = INTERNVL_LORA_SCALE):
        self._raw: dict[str, tuple[Path | None, str]] = {}  # plain key -> (file or None: `state`, raw key)
        self._state = state or {}
        self.shapes: dict[str, tuple[int, ...]] = {}
        lora_keys = {}
        for f in files:
            with safe_open(str(f), framework="pt") as h:
                for key in h.keys():
                    if key in lora_keys or plain_key(key) in self._raw:
                        raise CheckpointError(f"{f.name} repeats the key {key} of another shard")
                    self._add(key, f, tuple(h.get_slice(key).get_shape()), lora_keys)
        for key, value in self._state.items():
            self._add(key, None, tuple(value.shape), lora_keys)
        _, self.pairs = split_lora({k: self._read(*where) for k, where in lora_keys.items()}, lora_scale)
        replaced, extra = adapter or ({}, {})
        self.replaced = replaced
        for key, pair in extra.items():
            if key in self.pairs:
                raise CheckpointError(f"{key} has LoRA pairs both in the checkpoint and in the adapter")
            self.pairs[key] = pair
        self.shapes.update({k: tuple(v.shape) for k, v in replaced.items()})
        lost = sorted(set(self.pairs) - set(self.shapes))
        if lost:
            raise CheckpointError(f"LoRA pairs for weights the checkpoint does not have: {lost[:5]}")
        misfit = [f"{k}: B A is {(p.b.shape[0], p.a.shape[1])}, the weight {self.shapes[k]}"
                  for k, p in sorted(self.pairs.items()) if (p.b.shape[0], p.a.shape[1]) != self.shapes[k]]
        if misfit:
            raise CheckpointError(f"LoRA pairs that do not fit their weights (an adapter of another model?): {misfit[:5]}")

    def _add(self, key: str, f: Path | None, shape: tuple, lora_keys: dict) -> None:
        if ".lora_" in key:
            lora_keys[key] = (f, key)
        else:
            self._raw[plain_key(key)] = (f, key)
            self.shapes[plain_key(key)] = shape

    def _read(self, f: Path | None, key: str) -> torch.Tensor:
        if f is None:
            return self._state[key]
        with safe_open(str(f), framework="pt") as h:
            return h.get_tensor(key)

    def __getitem__(self, key: str) -> torch.Tensor:
        """The tensor of `key` in float32, its LoRA delta added."""
        t = self.replaced[key] if key in self.replaced else self._read(*self._raw[key])
        return t.float() + self.pairs[key].delta() if key in self.pairs else t.float()


def _draw_rows(base: torch.Tensor, rows: int, seed: int) -> torch.Tensor:
    """`rows` new rows from a diagonal Gaussian fitted to the existing rows (per-dimension mean and std).

    New tokens then start with the statistics of real ones instead of zeros, which would give every action
    token the same logit; the seed makes the import reproducible.
    """
    base = base.float()
    noise = torch.randn(rows, base.shape[1], generator=torch.Generator().manual_seed(seed))
    return base.mean(0) + base.std(0) * noise


EMBED, LM_HEAD = GLOBAL_KEYS["embed.weight"], GLOBAL_KEYS["head_text.weight"]


def check_internvl_keys(shapes: dict[str, tuple[int, ...]], cfg: LinkVLAConfig) -> bool:
    """CheckpointError listing the missing, unexpected and mis-shaped keys together; else whether the
    action and goal rows must be drawn (embed_tokens and lm_head have K_text rows: a base InternVL2
    checkpoint) or are there (V rows: a LinkVLA checkpoint)."""
    expected = LinkVLA.parameter_shapes(cfg)
    key_map = internvl_key_map(cfg)
    assert set(key_map) | {HEAD_ACTION} == set(expected), "keymap.py and the model disagree; update the tables"
    vocab, width = expected["embed.weight"]
    text = cfg.language.text_vocab
    allowed = {ours: {expected[ours]} for ours in key_map}
    allowed["embed.weight"] = allowed["head_text.weight"] = {(text, width), (vocab, width)}
    theirs = set(key_map.values())
    missing = sorted(theirs - shapes.keys())
    unexpected = sorted(shapes.keys() - theirs)
    bad_shape = [
        f"{key}: {shapes[key]}, expected {' or '.join(map(str, sorted(allowed[ours])))}"
        for ours, key in key_map.items()
        if key in shapes and shapes[key] not in allowed[ours]
    ]
    if not (missing or unexpected or bad_shape) and shapes[EMBED][0] != shapes[LM_HEAD][0]:
        bad_shape.append(f"{EMBED} has {shapes[EMBED][0]} rows but {LM_HEAD} {shapes[LM_HEAD][0]}")
    if missing or unexpected or bad_shape:
        lines = [f"checkpoint does not match the {cfg.name} model:"]
        for title, items in (("missing", missing), ("unexpected", unexpected), ("wrong shape", bad_shape)):
            if items:
                more = " ..." if len(items) > 20 else ""
                lines.append(f"  {title} ({len(items)}): " + ", ".join(items[:20]) + more)
        raise CheckpointError("\n".join(lines))
    return shapes[EMBED][0] == text


def internvl_tensors(tensors: Tensors, cfg: LinkVLAConfig):
    """(our parameter name, float32 tensor) for every parameter, one at a time, the vocabulary extended."""
    drawn = check_internvl_keys(tensors.shapes, cfg)
    text, vocab = cfg.language.text_vocab, cfg.layout.vocab_size
    for ours, theirs in internvl_key_map(cfg).items():
        t = tensors[theirs]
        if ours == "embed.weight" and drawn:
            t = torch.cat([t, _draw_rows(t, vocab - text, NEW_ROW_SEED)])
        elif ours == "head_text.weight":
            yield HEAD_ACTION, _draw_rows(t, vocab - text, NEW_ROW_SEED + 1) if drawn else t[text:]
            t = t[:text]
        yield ours, t


def convert_internvl_state(state: dict[str, torch.Tensor], cfg: LinkVLAConfig) -> dict[str, torch.Tensor]:
    """InternVL-named tensors (PEFT-wrapped LoRA pairs merged) -> LinkVLA(cfg) state dict, float32,
    vocabulary extended."""
    return dict(internvl_tensors(Tensors(state=state), cfg))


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


@dataclass(frozen=True)
class Imported:
    model: LinkVLA
    tokenizer: Tokenizer
    source: dict  # what bundle.json records of where the weights came from


def import_internvl(directory: str | Path, action: ActionConfig | None = None, name: str | None = None,
                    lora: str | Path | None = None) -> Imported:
    """LinkVLA, its tokenizer and its `source` record from a local InternVL2-format checkpoint directory
    (no hub access); lora: a PEFT adapter directory merged into it.

    The files and the tokenizer are checked before any weight is read. The model is built without
    initialising its weights and filled one tensor at a time, so the peak is the float32 model plus one
    tensor. The record says whether the action and goal rows were drawn here (a base checkpoint, not
    trained for actions: export/check.py holds it to looser quantization bounds)."""
    ckpt = inspect_checkpoint(directory)
    if ckpt.kind != "internvl":
        raise CheckpointError(f"{ckpt.path} is a toolkit checkpoint; read it with load_checkpoint()")
    cfg = LinkVLAConfig.from_internvl(json.loads((ckpt.path / "config.json").read_text()),
                                      name=name or ckpt.path.name, action=action)
    tokenizer = checkpoint_tokenizer(ckpt, cfg)
    adapter, adapter_info = (None, None)
    if lora is not None:
        replaced, pairs, adapter_info = read_adapter(lora)
        adapter = (replaced, pairs)
    tensors = Tensors(ckpt.weights, adapter=adapter)
    drawn = check_internvl_keys(tensors.shapes, cfg)
    with torch.device("meta"):
        model = LinkVLA(cfg)
    model.to_empty(device="cpu")
    params = dict(model.named_parameters())
    with torch.no_grad():
        for ours, t in internvl_tensors(tensors, cfg):
            params[ours].copy_(t)
    source = {"kind": "internvl", "path": str(ckpt.path.resolve()), "tokenizer": ckpt.tokenizer,
              "action_rows": f"drawn at import, seed {NEW_ROW_SEED}" if drawn else "from the checkpoint"}
    if tensors.pairs and adapter_info is None:
        source["lora"] = {"in_checkpoint": len(tensors.pairs), "scale": INTERNVL_LORA_SCALE}
    if adapter_info is not None:
        source["lora"] = adapter_info
    return Imported(model.eval(), tokenizer, source)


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
