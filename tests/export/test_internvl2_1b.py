"""The internvl2-1b preset, built on the meta device (no weights allocated)."""

import json
from pathlib import Path

import torch
from linkvla.export import LinkVLA, LinkVLAConfig, preset
from linkvla.export.keymap import internvl_key_map

# OpenGVLab/InternVL2-1B config.json, copied into tests/data so a clean clone has it
REFERENCE_CONFIG = Path(__file__).resolve().parents[1] / "data" / "internvl2-1b-config.json"

# By hand from docs/facts.md, "InternVL2-1B" (weights + biases):
#   vision: embeddings 1,024 + 1,025*1,024 + 3*14*14*1,024 + 1,024 = 1,653,760
#           per layer qkv 3,148,800 + proj 1,049,600 + fc1 4,198,400 + fc2 4,195,328 + norms 4,096 + ls 2,048
#           = 12,598,272, x 24 = 302,358,528                         -> 304,012,288
#   mlp1:   LN 8,192 + 4,096*896 + 896 + 896*896 + 896               ->   4,482,816
#   LLM:    embed and lm_head 151,655*896 = 135,882,880 each; per layer q 803,712 + k, v 114,816 each +
#           o 802,816 + gate, up, down 4,358,144 each + norms 1,792 = 14,912,384, x 24; final norm 896
#                                                                    -> 629,663,872
INTERNVL2_1B_PARAMS = 938_158_976
# The action and goal tokens add 5,656 + 2 rows to the embedding and to the head.
EXTENDED_PARAMS = INTERNVL2_1B_PARAMS + 2 * (5_656 + 2) * 896  # 948,298,112


def _meta_model():
    with torch.device("meta"):
        return LinkVLA(preset("internvl2-1b"))


def test_parameter_count_before_and_after_the_vocabulary_extension():
    model = _meta_model()
    total = sum(p.numel() for p in model.parameters())
    assert total == EXTENDED_PARAMS
    added = model.embed.weight[model.layout.text_vocab :].numel() + model.head_action.weight.numel()
    assert total - added == INTERNVL2_1B_PARAMS


def test_key_names_are_exactly_those_of_facts_md():
    facts = {
        "vision_model.embeddings.class_embedding", "vision_model.embeddings.position_embedding",
        "vision_model.embeddings.patch_embedding.weight", "vision_model.embeddings.patch_embedding.bias",
        "language_model.model.embed_tokens.weight", "language_model.model.norm.weight", "language_model.lm_head.weight",
    }
    facts |= {f"mlp1.{i}.{w}" for i in (0, 1, 3) for w in ("weight", "bias")}
    for n in range(24):
        v = f"vision_model.encoder.layers.{n}"
        facts |= {f"{v}.{m}.{w}" for m in ("attn.qkv", "attn.proj", "mlp.fc1", "mlp.fc2", "norm1", "norm2") for w in ("weight", "bias")}
        facts |= {f"{v}.ls1", f"{v}.ls2"}
        t = f"language_model.model.layers.{n}"
        facts |= {f"{t}.self_attn.{p}.weight" for p in ("q_proj", "k_proj", "v_proj", "o_proj")}
        facts |= {f"{t}.self_attn.{p}.bias" for p in ("q_proj", "k_proj", "v_proj")}  # o_proj has no bias
        facts |= {f"{t}.mlp.{p}.weight" for p in ("gate_proj", "up_proj", "down_proj")}
        facts |= {f"{t}.input_layernorm.weight", f"{t}.post_attention_layernorm.weight"}
    model = _meta_model()
    key_map = internvl_key_map(model.cfg)
    assert set(key_map) | {"head_action.weight"} == set(model.state_dict())  # the action rows are ours alone
    assert set(key_map.values()) == facts


def test_preset_equals_the_published_config_json():
    cfg = LinkVLAConfig.from_internvl(json.loads(REFERENCE_CONFIG.read_text()), name="internvl2-1b")
    assert cfg == preset("internvl2-1b")
    assert cfg.tokens_per_tile == 256 and cfg.language.head_dim == 64
    assert cfg.tiles_per_frame * cfg.tokens_per_tile == 512  # SimLingo's 2 x 1 tiles
