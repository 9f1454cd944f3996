"""Import SimLingo's checkpoint as published (Hugging Face RenzKa/simlingo; docs/facts.md, "SimLingo's model").

    SIMLINGO_DIR/.hydra/config.yaml                          the training config: LoRA r and alpha, the heads
    SIMLINGO_DIR/checkpoints/epoch=013.ckpt/pytorch_model.pt  one flat state dict (DeepSpeed's zero_to_fp32)
    INTERNVL2_DIR  (--base)                                  InternVL2-1B's config.json and tokenizer files

The state dict is SimLingo's DrivingModel.state_dict(): InternVL's vision tower and mlp1 under
`vision_model.image_encoder.model.`, Qwen2 wrapped by PEFT under `language_model.model.base_model.model.`
(LoRA unmerged on the seven linear layers of each block, merged here as W + (alpha / r) B A), the embedding
and LM head again under alias names, the driving adaptor and the waypoint encoder. Frozen tensors may be
float16 and trained ones float32; everything is read as float32.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml
from linkvla.core.simlingo_prompt import SIMLINGO_ADDED
from tokenizers import AddedToken, Tokenizer

from .checkpoint import CheckpointError, Tensors, read_tokenizer
from .config import LinkVLAConfig
from .keymap import internvl_key_map
from .simlingo import DrivingHeadConfig, SimLingo, SimLingoConfig

HYDRA_CONFIG = ".hydra/config.yaml"
WEIGHTS_GLOB = "checkpoints/*/pytorch_model.pt"
VISION_PREFIX = "vision_model.image_encoder.model."  # + InternVL's own names (vision_model.*, mlp1.*)
LLM_PREFIX = "language_model.model."  # + Qwen2ForCausalLM's names, once PEFT's wrapper names are stripped
# The same tensors under a second name: LLM.__init__ sets model.embed_tokens on Qwen2ForCausalLM, and the
# LanguageAdaptor holds the embedding and the LM head (models/language_model/llm.py, models/adaptors/adaptors.py).
ALIASES = {"language_model.model.embed_tokens.weight": "embed.weight",
           "adaptors.language.embed_tokens.weight": "embed.weight",
           "adaptors.language.lm_head.weight": "head_text.weight"}
# ours -> SimLingo's, for what only SimLingo has (DrivingAdaptor with predict_route_as_wps and speed_wps_mode
# '2d'; WaypointInputAdaptor)
HEAD_KEYS = {
    "driving.query_path": "adaptors.driving.query_embeds_wps",
    "driving.query_speed": "adaptors.driving.query_embeds_speed",
    **{f"driving.route_head.{i}.{p}": f"adaptors.driving.route_head.{i}.{p}"
       for i, ps in ((0, ("weight", "bias")), (2, ("weight", "bias")), (4, ("weight",))) for p in ps},
    **{f"driving.speed_head.{i}.{p}": f"adaptors.driving.speed_wps_head.{i}.{p}"
       for i, ps in ((0, ("weight", "bias")), (2, ("weight",))) for p in ps},
    **{f"wp_encoder.mlp.{i}.{p}": f"wp_encoder.mlp.{i}.{p}" for i in (0, 2, 4) for p in ("weight", "bias")},
}


class SimLingoError(CheckpointError):
    """SimLingo's files are missing, unreadable or do not fit each other; the message says which and what to do."""


@dataclass(frozen=True)
class SimLingoDir:
    path: Path
    config: dict  # .hydra/config.yaml
    weights: Path


def is_simlingo_dir(path: Path) -> bool:
    return (Path(path) / HYDRA_CONFIG).is_file()


def inspect_simlingo(directory: str | Path) -> SimLingoDir:
    path = Path(directory)
    config_file = path / HYDRA_CONFIG
    weights = sorted(path.glob(WEIGHTS_GLOB))
    missing = [what for what, ok in ((HYDRA_CONFIG, config_file.is_file()), (WEIGHTS_GLOB, bool(weights))) if not ok]
    if missing:
        raise SimLingoError(f"{path} is not SimLingo's checkpoint directory: no {' and no '.join(missing)} (the layout "
                            "of the Hugging Face download RenzKa/simlingo)")
    if len(weights) > 1:
        raise SimLingoError(f"{path} holds {len(weights)} checkpoints ({', '.join(str(w.relative_to(path)) for w in weights)}); "
                            "keep the one to export")
    try:
        config = yaml.safe_load(config_file.read_text())
    except yaml.YAMLError as e:
        raise SimLingoError(f"{config_file} is not readable YAML: {e}") from None
    return SimLingoDir(path, config if isinstance(config, dict) else {}, weights[0])


def _setting(config: dict, dotted: str, where: Path):
    node = config
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise SimLingoError(f"{where / HYDRA_CONFIG} has no {dotted}; it is not a SimLingo training config")
        node = node[part]
    return node


def lora_setting(ckpt: SimLingoDir) -> dict:
    """r, alpha and the merge scale alpha / r, from the checkpoint's own training config."""
    lm = _setting(ckpt.config, "model.language_model", ckpt.path)
    if not lm.get("lora", False):
        return {"lora": False}
    r, alpha = lm.get("lora_r"), lm.get("lora_alpha")
    if not (isinstance(r, int) and r > 0 and isinstance(alpha, (int, float))):
        raise SimLingoError(f"{ckpt.path / HYDRA_CONFIG}: model.language_model needs a positive integer lora_r and a "
                            f"number lora_alpha, got {r!r}, {alpha!r}")
    return {"lora": True, "r": r, "lora_alpha": alpha, "scale": alpha / r}


def head_config(ckpt: SimLingoDir) -> DrivingHeadConfig:
    route, speed = (_setting(ckpt.config, k, ckpt.path) for k in ("model.predict_route_as_wps", "model.speed_wps_mode"))
    if route is not True or speed != "2d":
        raise SimLingoError(f"{ckpt.path / HYDRA_CONFIG}: predict_route_as_wps={route!r}, speed_wps_mode={speed!r}; the "
                            "toolkit plans with SimLingo's published heads (route waypoints and 2-D speed waypoints)")
    return DrivingHeadConfig()


def base_files(base: Path | None) -> tuple[dict, Tokenizer]:
    """InternVL2-1B's config.json and its tokenizer (tokenizer.json, or Qwen2's slow files), SimLingo's added
    tokens appended in its order."""
    if base is None:
        raise SimLingoError("SimLingo's checkpoint holds every weight but no tokenizer or model config: give the "
                            "InternVL2-1B directory it was trained from with --base INTERNVL2_DIR (its config.json "
                            "and tokenizer files)")
    config_file = base / "config.json"
    if not config_file.is_file():
        raise SimLingoError(f"--base {base}: no config.json; give the published InternVL2-1B directory")
    try:
        tok = read_tokenizer(base)
    except CheckpointError as e:
        raise SimLingoError(f"--base: {e}") from None
    tok.add_special_tokens([AddedToken(t, special=True, normalized=False) for t in SIMLINGO_ADDED])
    return json.loads(config_file.read_text()), tok


def read_state(weights: Path) -> dict[str, torch.Tensor]:
    try:
        state = torch.load(str(weights), map_location="cpu", weights_only=True, mmap=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError) as e:
        raise SimLingoError(f"{weights} cannot be read as a PyTorch state dict (truncated, or not a torch.save file; "
                            f"download it again): {str(e).splitlines()[0]}") from None
    if not (isinstance(state, dict) and state and all(isinstance(v, torch.Tensor) for v in state.values())):
        raise SimLingoError(f"{weights}: expected one flat state dict of tensors, as DeepSpeed's zero_to_fp32 writes it; "
                            f"got {type(state).__name__} with keys {list(state)[:5] if isinstance(state, dict) else ''}")
    return state


def simlingo_key_map(cfg: SimLingoConfig) -> dict[str, str]:
    """Every parameter of SimLingo(cfg) -> its key in SimLingo's state dict, PEFT's wrapper names stripped."""
    internvl = internvl_key_map(LinkVLAConfig(name=cfg.name, vision=cfg.vision, language=cfg.language))
    out = {ours: (LLM_PREFIX + theirs.removeprefix("language_model.") if theirs.startswith("language_model.")
                  else VISION_PREFIX + theirs) for ours, theirs in internvl.items()}
    return {**out, **HEAD_KEYS}


def check_keys(shapes: dict[str, tuple], cfg: SimLingoConfig, where: Path, base: Path) -> None:
    expected = SimLingo.parameter_shapes(cfg)
    key_map = simlingo_key_map(cfg)
    assert set(key_map) == set(expected), "simlingo_checkpoint.py and the model disagree; update the tables"
    theirs = {k: expected[ours] for ours, k in key_map.items()} | {k: expected[ours] for k, ours in ALIASES.items()}
    missing = sorted(set(theirs) - set(shapes) - set(ALIASES))
    unexpected = sorted(set(shapes) - set(theirs))
    different = [f"{k}: {shapes[k]}, the base's config.json gives {theirs[k]}" for k in sorted(theirs)
                 if k in shapes and tuple(shapes[k]) != theirs[k]]
    if missing or unexpected or different:
        lines = [f"{where} does not fit SimLingo on the base {base}:"]
        for title, items in (("missing", missing), ("unexpected", unexpected), ("different", different)):
            if items:
                lines.append(f"  {title} ({len(items)}): " + ", ".join(items[:12]) + (" ..." if len(items) > 12 else ""))
        if different:
            lines.append("  Is --base the InternVL2 model this checkpoint was trained from?")
        raise SimLingoError("\n".join(lines))


@dataclass(frozen=True)
class ImportedSimLingo:
    model: SimLingo
    tokenizer: Tokenizer
    source: dict


def import_simlingo(directory: str | Path, base: str | Path | None) -> ImportedSimLingo:
    """SimLingo's model, its tokenizer and the bundle's `source` record; every file is checked before a weight
    is copied, and every problem found is named in one SimLingoError."""
    ckpt = inspect_simlingo(directory)
    base = None if base is None else Path(base)
    config_json, tokenizer = base_files(base)
    lora, head = lora_setting(ckpt), head_config(ckpt)
    try:
        b = LinkVLAConfig.from_internvl(config_json, name="simlingo")
    except ValueError as e:
        raise SimLingoError(f"--base {base}: {e}") from None
    cfg = SimLingoConfig(name="simlingo", vision=b.vision, language=b.language, head=head)
    tensors = Tensors(state=read_state(ckpt.weights), lora_scale=lora.get("scale", 1.0))
    if tensors.pairs and not lora["lora"]:
        raise SimLingoError(f"{ckpt.weights} holds LoRA pairs but {HYDRA_CONFIG} says lora: false")
    check_keys(tensors.shapes, cfg, ckpt.weights, base)
    ranks = sorted({p.a.shape[0] for p in tensors.pairs.values()})
    if lora["lora"] and ranks != [lora["r"]]:
        raise SimLingoError(f"{ckpt.weights}: LoRA ranks {ranks} differ from lora_r = {lora['r']} in {HYDRA_CONFIG}")
    with torch.device("meta"):
        model = SimLingo(cfg)
    model.to_empty(device="cpu")
    params = dict(model.named_parameters())
    with torch.no_grad():
        for ours, theirs in simlingo_key_map(cfg).items():
            params[ours].copy_(tensors[theirs])
    source = {"kind": "simlingo", "path": str(ckpt.path.resolve()), "weights": str(ckpt.weights.relative_to(ckpt.path)),
              "base": str(base.resolve()), "lora": {**lora, "pairs": len(tensors.pairs)}}
    return ImportedSimLingo(model.eval(), tokenizer, source)
