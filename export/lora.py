"""LoRA: fold low-rank adapters into the base weights before export, W <- W + s B A.

Two ways an adapter reaches the exporter:
- inside the checkpoint, PEFT-wrapped (`language_model.base_model.model. ... .lora_A.weight`), as InternVL's
  wrap_llm_lora / wrap_backbone_lora leave a trained model: s = lora_alpha / r = 2, InternVL's setting
  (LinkVLA: rank 32, alpha 64; docs/facts.md, "The model");
- as a PEFT adapter directory (`adapter_config.json` + `adapter_model.safetensors`, what `save_pretrained`
  writes): s = lora_alpha / r, or lora_alpha / sqrt(r) with rsLoRA, from its config. Its keys are relative
  to the wrapped module, usually the language model (LinkVLA adapts that); `modules_to_save` come as whole
  tensors that replace the base ones.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import torch
from safetensors.torch import load_file

ADAPTER_CONFIG, ADAPTER_WEIGHTS = "adapter_config.json", "adapter_model.safetensors"
INTERNVL_LORA_SCALE = 2.0  # lora_alpha = 2 r in InternVL's wrappers
PEFT_PREFIX = "base_model.model."
# Where an adapter key's first component puts it in the InternVL checkpoint: Qwen2's own module paths
# (an adapter saved from the language model, the usual case) or InternVL's top-level ones.
ADAPTER_ROOTS = {
    "model.": "language_model.model.",
    "lm_head.": "language_model.lm_head.",
    "language_model.": "language_model.",
    "vision_model.": "vision_model.",
    "mlp1.": "mlp1.",
}
# PEFT options that change the merge beyond W + s B A; refused rather than merged wrongly.
_UNSUPPORTED = {"use_dora": False, "rank_pattern": {}, "alpha_pattern": {}, "bias": "none", "fan_in_fan_out": False}

_LORA = re.compile(r"^(?P<base>.+)\.lora_(?P<ab>[AB])(?:\.default)?\.weight$")


class AdapterError(ValueError):
    """An adapter this exporter cannot merge exactly; the message says what to do instead."""


@dataclass(frozen=True)
class LoraPair:
    a: torch.Tensor  # (r, in)
    b: torch.Tensor  # (out, r)
    scale: float

    def delta(self) -> torch.Tensor:
        return self.scale * (self.b.float() @ self.a.float())  # (out, in)


def plain_key(key: str) -> str:
    """A checkpoint key without PEFT's wrapper names (`base_model.model.`, `.base_layer`)."""
    return key.replace(PEFT_PREFIX, "").replace(".base_layer.", ".")


def split_lora(state: dict[str, torch.Tensor], scale: float = INTERNVL_LORA_SCALE) -> tuple[dict, dict[str, LoraPair]]:
    """(plain tensors, LoRA pairs by the weight key they modify) of a PEFT-wrapped state dict."""
    plain: dict[str, torch.Tensor] = {}
    halves: dict[str, dict[str, torch.Tensor]] = {}
    for key, value in state.items():
        m = _LORA.match(key)
        if m:
            halves.setdefault(plain_key(m["base"]) + ".weight", {})[m["ab"]] = value
        else:
            plain[plain_key(key)] = value
    pairs = {}
    for weight_key, ab in sorted(halves.items()):
        if set(ab) != {"A", "B"}:
            raise AdapterError(f"incomplete LoRA adapter for {weight_key}: has only lora_{''.join(sorted(ab))}")
        pairs[weight_key] = LoraPair(ab["A"], ab["B"], scale)
    return plain, pairs


def merge_lora(state: dict[str, torch.Tensor], alpha_over_rank: float = INTERNVL_LORA_SCALE) -> dict[str, torch.Tensor]:
    """Fold the LoRA pairs of a PEFT-wrapped state dict into its base weights."""
    plain, pairs = split_lora(state, alpha_over_rank)
    for weight_key, pair in pairs.items():
        if weight_key not in plain:
            raise AdapterError(f"incomplete LoRA adapter for {weight_key}: the base weight is not in the checkpoint")
        w = plain[weight_key]
        plain[weight_key] = (w.float() + pair.delta()).to(w.dtype)
    return plain


def adapter_scale(config: dict, where: Path) -> float:
    """s of W + s B A from a PEFT LoraConfig (adapter_config.json)."""
    if config.get("peft_type", "LORA") != "LORA":
        raise AdapterError(f"{where}: peft_type {config.get('peft_type')!r}; only LORA adapters are merged")
    odd = {k: config[k] for k, default in _UNSUPPORTED.items() if config.get(k, default) not in (default, None)}
    if odd:
        raise AdapterError(f"{where}: {odd} changes the merge beyond W + (alpha / r) B A, which this exporter does; "
                           "merge with peft (merge_and_unload), save the merged model and export that")
    r, alpha = config.get("r"), config.get("lora_alpha")
    if not (isinstance(r, int) and r > 0 and isinstance(alpha, (int, float))):
        raise AdapterError(f"{where}: expected a positive integer `r` and a number `lora_alpha`, got r={r!r}, "
                           f"lora_alpha={alpha!r}")
    return alpha / math.sqrt(r) if config.get("use_rslora") else alpha / r


def _rooted(key: str, where: Path) -> str:
    for prefix, root in ADAPTER_ROOTS.items():
        if key.startswith(prefix):
            return root + key[len(prefix):]
    raise AdapterError(f"{where}: adapter key {key!r} is not under any module this checkpoint has "
                       f"({', '.join(ADAPTER_ROOTS)})")


def read_adapter(directory: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, LoraPair], dict]:
    """A PEFT adapter directory -> (whole tensors that replace base ones, LoRA pairs, what the bundle's
    `source` records of it), every key in the InternVL checkpoint's names."""
    directory = Path(directory)
    config_file, weights = directory / ADAPTER_CONFIG, directory / ADAPTER_WEIGHTS
    missing = [f.name for f in (config_file, weights) if not f.is_file()]
    if missing:
        raise AdapterError(f"--lora {directory}: no {' or '.join(missing)}; expected a PEFT adapter directory "
                           f"({ADAPTER_CONFIG} + {ADAPTER_WEIGHTS}, as PeftModel.save_pretrained writes it)")
    config = json.loads(config_file.read_text())
    scale = adapter_scale(config, config_file)
    plain, pairs = split_lora(load_file(str(weights)), scale)
    replaced = {_rooted(k, weights): v for k, v in plain.items()}
    pairs = {_rooted(k, weights): p for k, p in pairs.items()}
    ranks = sorted({p.a.shape[0] for p in pairs.values()})
    if ranks != [config["r"]]:
        raise AdapterError(f"{weights}: LoRA ranks {ranks} differ from r = {config['r']} in {ADAPTER_CONFIG}")
    info = {"path": str(directory.resolve()), "r": config["r"], "lora_alpha": config["lora_alpha"],
            "use_rslora": bool(config.get("use_rslora")), "scale": scale, "pairs": len(pairs),
            "target_modules": config.get("target_modules"), "modules_to_save": sorted(replaced)}
    return replaced, pairs, info
