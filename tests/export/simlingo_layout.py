"""A tiny checkpoint in SimLingo's published layout, and the InternVL2 base directory it needs. Imports nothing of
linkvla: the module tree is SimLingo's own (models/driving.py, adaptors.py, llm.py, encoder/), built from
transformers' Qwen2 wrapped by peft as SimLingo's LLM class wraps it, so the state dict's key names, aliases and
dtypes are the ones SimLingo's DrivingModel.state_dict() produces.

    python tests/export/simlingo_layout.py DIR      # DIR/simlingo (the checkpoint), DIR/base (InternVL2 files)

    simlingo/.hydra/config.yaml                            model.language_model.lora_r / lora_alpha, the heads
    simlingo/checkpoints/epoch=013.ckpt/pytorch_model.pt   one flat state dict: base weights float16, trained float32
    base/config.json, base/tokenizer.json                  InternVL2-1B's config with the tiny sizes; a byte-level BPE
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import torch
import yaml
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from torch import nn

PUBLISHED_CONFIG = Path(__file__).resolve().parents[1] / "data" / "internvl2-1b-config.json"
CHAT_TOKENS = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<img>", "</img>", "<IMG_CONTEXT>", "<quad>", "</quad>"]
CORPUS = ["Current speed: 5.2 m/s. Target waypoint: . Predict the waypoints. Waypoints:",
          "What should the ego do next? Slow down for the car ahead, then follow the road.",
          "user assistant 0123456789 . , : ? !"]


@dataclass(frozen=True)
class Sizes:
    tile: int = 56  # 4 x 4 patches of 14: 4 image tokens a tile after pixel shuffle
    vision: int = 32
    vision_layers: int = 2
    vision_heads: int = 2
    vision_mlp: int = 64
    hidden: int = 32
    layers: int = 2
    heads: int = 4
    kv_heads: int = 2
    intermediate: int = 64
    lora_r: int = 4
    lora_alpha: int = 12  # alpha / r = 3, not the published 64 / 32: the scale must come from the file


def tokenizer() -> Tokenizer:
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    tok.train_from_iterator(CORPUS, trainers.BpeTrainer(vocab_size=300, special_tokens=CHAT_TOKENS,
                                                        initial_alphabet=pre_tokenizers.ByteLevel.alphabet()))
    return tok


def base_config(s: Sizes, vocab: int) -> dict:
    d = json.loads(PUBLISHED_CONFIG.read_text())
    d["force_image_size"] = s.tile
    d["vision_config"].update(image_size=s.tile, hidden_size=s.vision, num_hidden_layers=s.vision_layers,
                              num_attention_heads=s.vision_heads, intermediate_size=s.vision_mlp)
    d["llm_config"].update(hidden_size=s.hidden, num_hidden_layers=s.layers, num_attention_heads=s.heads,
                           num_key_value_heads=s.kv_heads, intermediate_size=s.intermediate, vocab_size=vocab)
    return d


def vision_state(s: Sizes, gen: torch.Generator) -> dict[str, torch.Tensor]:
    """InternViT and mlp1 under InternVL's own names (modeling_intern_vit.py, modeling_internvl_chat.py)."""
    d, f, g, a = s.vision, s.vision_mlp, s.tile // 14, s.hidden
    shapes = {"vision_model.embeddings.class_embedding": (1, 1, d), "vision_model.embeddings.patch_embedding.weight": (d, 3, 14, 14),
              "vision_model.embeddings.patch_embedding.bias": (d,), "vision_model.embeddings.position_embedding": (1, 1 + g * g, d),
              "mlp1.0.weight": (4 * d,), "mlp1.0.bias": (4 * d,), "mlp1.1.weight": (a, 4 * d), "mlp1.1.bias": (a,),
              "mlp1.3.weight": (a, a), "mlp1.3.bias": (a,)}
    for i in range(s.vision_layers):
        layer = f"vision_model.encoder.layers.{i}."
        shapes.update({layer + k: v for k, v in {
            "norm1.weight": (d,), "norm1.bias": (d,), "attn.qkv.weight": (3 * d, d), "attn.qkv.bias": (3 * d,),
            "attn.proj.weight": (d, d), "attn.proj.bias": (d,), "ls1": (d,), "norm2.weight": (d,), "norm2.bias": (d,),
            "mlp.fc1.weight": (f, d), "mlp.fc1.bias": (f,), "mlp.fc2.weight": (d, f), "mlp.fc2.bias": (d,), "ls2": (d,)}.items()})
    return {k: torch.randn(shape, generator=gen) * (0.2 if len(shape) > 1 else 0.1) + (1.0 if "norm" in k and "weight" in k else 0.0)
            for k, shape in shapes.items()}


class _Holder(nn.Module):
    def __init__(self, **children):
        super().__init__()
        for name, child in children.items():
            setattr(self, name, child)


class _Params(nn.Module):
    """A module whose parameters are given by (dotted) name, as InternVL's vision tower and mlp1 hold them."""

    def __init__(self, state: dict[str, torch.Tensor]):
        super().__init__()
        self._names = {}
        for k, v in state.items():
            safe = k.replace(".", "__")
            self._names[safe] = k
            self.register_parameter(safe, nn.Parameter(v))

    def _save_to_state_dict(self, destination, prefix, keep_vars):
        for safe, k in self._names.items():
            destination[prefix + k] = getattr(self, safe).detach()


def simlingo_tree(s: Sizes, vocab: int, config: dict, seed: int = 0):
    """SimLingo's DrivingModel attribute tree with random weights -> (tree, peft-wrapped Qwen2)."""
    import peft
    import transformers

    gen = torch.Generator().manual_seed(seed)
    t = config["llm_config"]
    qwen = transformers.Qwen2ForCausalLM(transformers.Qwen2Config(
        vocab_size=vocab, hidden_size=s.hidden, intermediate_size=s.intermediate, num_hidden_layers=s.layers,
        num_attention_heads=s.heads, num_key_value_heads=s.kv_heads, rope_theta=t["rope_theta"],
        rms_norm_eps=t["rms_norm_eps"], tie_word_embeddings=False, max_position_embeddings=4096))
    with torch.no_grad():
        for name, p in qwen.named_parameters():  # frozen in SimLingo: stored as float16, so make them exact in it
            p.copy_((torch.randn(p.shape, generator=gen) * 0.2 + (1.0 if "norm" in name else 0.0)).half().float())
    qwen.embed_tokens = qwen.model.embed_tokens  # LLM.__init__: self.model.embed_tokens = self.model.base_model.embed_tokens
    wrapped = peft.get_peft_model(qwen, peft.LoraConfig(r=s.lora_r, lora_alpha=s.lora_alpha, lora_dropout=0.1,
                                                        target_modules="all-linear"))
    with torch.no_grad():
        for name, p in wrapped.named_parameters():
            if "lora_" in name:  # lora_B starts at zero; make every term count
                p.copy_(torch.randn(p.shape, generator=gen) * 0.2)
    a, m = s.hidden, 256
    driving = _Holder(
        query_embeds_wps=nn.Parameter(torch.randn(1, 20, a, generator=gen)),
        query_embeds_speed=nn.Parameter(torch.randn(1, 10, a, generator=gen)),
        route_head=nn.Sequential(nn.Linear(a, 2 * m), nn.SiLU(), nn.Linear(2 * m, m), nn.SiLU(), nn.Linear(m, 2, bias=False)),
        speed_wps_head=nn.Sequential(nn.Linear(a, m), nn.SiLU(), nn.Linear(m, 2, bias=False)))
    wp_encoder = _Holder(mlp=nn.Sequential(nn.Linear(2, 256), nn.ReLU(), nn.Linear(256, 512), nn.ReLU(), nn.Linear(512, a)))
    with torch.no_grad():  # small enough that the route steps are about a metre, as a trained head's
        for module, std in ((driving, 0.05), (wp_encoder, 0.2)):
            for p in module.parameters():
                p.copy_(torch.randn(p.shape, generator=gen) * std)
    tree = _Holder(
        vision_model=_Holder(image_encoder=_Holder(model=_Params(vision_state(s, gen)))),
        language_model=_Holder(model=wrapped),
        adaptors=_Holder(language=_Holder(embed_tokens=wrapped.model.embed_tokens, lm_head=wrapped.lm_head),
                         driving=driving),
        wp_encoder=wp_encoder)
    return tree, wrapped


def hydra_config(s: Sizes) -> dict:
    """The parts of SimLingo's .hydra/config.yaml the exporter reads (config/experiment/simlingo_seed1.yaml)."""
    return {"model": {"lr": 3e-5, "predict_route_as_wps": True, "speed_wps_mode": "2d",
                      "language_model": {"variant": "OpenGVLab/InternVL2-1B", "lora": True, "lora_alpha": s.lora_alpha,
                                         "lora_r": s.lora_r, "lora_dropout": 0.1},
                      "vision_model": {"variant": "OpenGVLab/InternVL2-1B"}},
            "data_module": {"base_dataset": {"cut_bottom_quarter": True, "route_as": "target_point_command"}}}


def write_layout(directory: Path, s: Sizes = Sizes(), seed: int = 0):
    """-> (simlingo dir, base dir, tree): the tree is what an oracle reads the weights from."""
    directory = Path(directory)
    base, ckpt = directory / "base", directory / "simlingo"
    base.mkdir(parents=True, exist_ok=True)
    tok = tokenizer()
    tok.save(str(base / "tokenizer.json"))
    config = base_config(s, tok.get_vocab_size(with_added_tokens=True))
    (base / "config.json").write_text(json.dumps(config, indent=2) + "\n")
    tree, _ = simlingo_tree(s, config["llm_config"]["vocab_size"], config, seed)
    (ckpt / ".hydra").mkdir(parents=True, exist_ok=True)
    (ckpt / ".hydra" / "config.yaml").write_text(yaml.safe_dump(hydra_config(s)))
    weights = ckpt / "checkpoints" / "epoch=013.ckpt" / "pytorch_model.pt"
    weights.parent.mkdir(parents=True)
    state = {k: (v.half() if k.startswith("language_model.") and "lora_" not in k
                 or k.startswith("adaptors.language.") else v.float()).clone() for k, v in tree.state_dict().items()}
    torch.save(state, weights)
    return ckpt, base, tree


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("directory", type=Path)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    ckpt, base, _ = write_layout(args.directory, seed=args.seed)
    print(f"wrote {ckpt} and {base}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
