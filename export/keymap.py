"""InternVL2 checkpoint key names -> this toolkit's parameter names, as literal data.

Left: our module paths (export/vision.py, export/qwen2_decoder.py, export/model.py). Right: the original
InternVL layout (docs/facts.md, "InternVL2-1B"). `{i}` is the layer index. No weight needs transposing: both sides
store nn.Linear weights as (out, in).
"""

from __future__ import annotations

from .config import LinkVLAConfig

GLOBAL_KEYS: dict[str, str] = {
    "vision.encoder.embeddings.class_embedding": "vision_model.embeddings.class_embedding",
    "vision.encoder.embeddings.position_embedding": "vision_model.embeddings.position_embedding",
    "vision.encoder.embeddings.patch_embedding.weight": "vision_model.embeddings.patch_embedding.weight",
    "vision.encoder.embeddings.patch_embedding.bias": "vision_model.embeddings.patch_embedding.bias",
    "vision.projector.norm.weight": "mlp1.0.weight",
    "vision.projector.norm.bias": "mlp1.0.bias",
    "vision.projector.fc1.weight": "mlp1.1.weight",
    "vision.projector.fc1.bias": "mlp1.1.bias",
    "vision.projector.fc2.weight": "mlp1.3.weight",
    "vision.projector.fc2.bias": "mlp1.3.bias",
    "embed.weight": "language_model.model.embed_tokens.weight",  # rows extended on import
    "decoder.norm.weight": "language_model.model.norm.weight",
    "head_text.weight": "language_model.lm_head.weight",  # lm_head rows [0, K_text)
}

# Ours only: rows [K_text, V) of the unified head. A base InternVL2 checkpoint has none (they are drawn
# on import); a LinkVLA checkpoint in InternVL layout carries them as the tail of lm_head.
HEAD_ACTION = "head_action.weight"

VISION_LAYER_KEYS: dict[str, str] = {
    "vision.encoder.blocks.{i}.norm1.weight": "vision_model.encoder.layers.{i}.norm1.weight",
    "vision.encoder.blocks.{i}.norm1.bias": "vision_model.encoder.layers.{i}.norm1.bias",
    "vision.encoder.blocks.{i}.attn.qkv.weight": "vision_model.encoder.layers.{i}.attn.qkv.weight",
    "vision.encoder.blocks.{i}.attn.qkv.bias": "vision_model.encoder.layers.{i}.attn.qkv.bias",
    "vision.encoder.blocks.{i}.attn.proj.weight": "vision_model.encoder.layers.{i}.attn.proj.weight",
    "vision.encoder.blocks.{i}.attn.proj.bias": "vision_model.encoder.layers.{i}.attn.proj.bias",
    "vision.encoder.blocks.{i}.ls1": "vision_model.encoder.layers.{i}.ls1",
    "vision.encoder.blocks.{i}.norm2.weight": "vision_model.encoder.layers.{i}.norm2.weight",
    "vision.encoder.blocks.{i}.norm2.bias": "vision_model.encoder.layers.{i}.norm2.bias",
    "vision.encoder.blocks.{i}.mlp.fc1.weight": "vision_model.encoder.layers.{i}.mlp.fc1.weight",
    "vision.encoder.blocks.{i}.mlp.fc1.bias": "vision_model.encoder.layers.{i}.mlp.fc1.bias",
    "vision.encoder.blocks.{i}.mlp.fc2.weight": "vision_model.encoder.layers.{i}.mlp.fc2.weight",
    "vision.encoder.blocks.{i}.mlp.fc2.bias": "vision_model.encoder.layers.{i}.mlp.fc2.bias",
    "vision.encoder.blocks.{i}.ls2": "vision_model.encoder.layers.{i}.ls2",
}

LANGUAGE_LAYER_KEYS: dict[str, str] = {
    "decoder.layers.{i}.attn_norm.weight": "language_model.model.layers.{i}.input_layernorm.weight",
    "decoder.layers.{i}.attn.wq.weight": "language_model.model.layers.{i}.self_attn.q_proj.weight",
    "decoder.layers.{i}.attn.wq.bias": "language_model.model.layers.{i}.self_attn.q_proj.bias",
    "decoder.layers.{i}.attn.wk.weight": "language_model.model.layers.{i}.self_attn.k_proj.weight",
    "decoder.layers.{i}.attn.wk.bias": "language_model.model.layers.{i}.self_attn.k_proj.bias",
    "decoder.layers.{i}.attn.wv.weight": "language_model.model.layers.{i}.self_attn.v_proj.weight",
    "decoder.layers.{i}.attn.wv.bias": "language_model.model.layers.{i}.self_attn.v_proj.bias",
    "decoder.layers.{i}.attn.wo.weight": "language_model.model.layers.{i}.self_attn.o_proj.weight",
    "decoder.layers.{i}.mlp_norm.weight": "language_model.model.layers.{i}.post_attention_layernorm.weight",
    "decoder.layers.{i}.mlp.gate.weight": "language_model.model.layers.{i}.mlp.gate_proj.weight",
    "decoder.layers.{i}.mlp.up.weight": "language_model.model.layers.{i}.mlp.up_proj.weight",
    "decoder.layers.{i}.mlp.down.weight": "language_model.model.layers.{i}.mlp.down_proj.weight",
}



def internvl_key_map(cfg: LinkVLAConfig) -> dict[str, str]:
    """Every parameter of LinkVLA(cfg) but head_action -> its InternVL checkpoint key."""
    out = dict(GLOBAL_KEYS)
    for table, n in ((VISION_LAYER_KEYS, cfg.vision.layers), (LANGUAGE_LAYER_KEYS, cfg.language.layers)):
        for i in range(n):
            out.update({ours.format(i=i): theirs.format(i=i) for ours, theirs in table.items()})
    return out
