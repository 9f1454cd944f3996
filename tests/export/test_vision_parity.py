"""Our InternViT and image path against transformers' InternVL implementation (different key names)."""

import pytest
import torch

transformers = pytest.importorskip("transformers")

from linkvla.export import LinkVLA, init_weights, preset  # noqa: E402

# transformers' InternVL (-hf layout) names -> ours. Tuples are fused: our qkv = cat(q, k, v) on dim 0.
HF_VISION_GLOBAL = {
    "vision.encoder.embeddings.class_embedding": "embeddings.cls_token",
    "vision.encoder.embeddings.position_embedding": "embeddings.position_embeddings",
    "vision.encoder.embeddings.patch_embedding.weight": "embeddings.patch_embeddings.projection.weight",
    "vision.encoder.embeddings.patch_embedding.bias": "embeddings.patch_embeddings.projection.bias",
}
HF_VISION_LAYER = {
    "norm1.weight": "layernorm_before.weight",
    "norm1.bias": "layernorm_before.bias",
    "attn.qkv.weight": ("attention.q_proj.weight", "attention.k_proj.weight", "attention.v_proj.weight"),
    "attn.qkv.bias": ("attention.q_proj.bias", "attention.k_proj.bias", "attention.v_proj.bias"),
    "attn.proj.weight": "attention.projection_layer.weight",
    "attn.proj.bias": "attention.projection_layer.bias",
    "ls1": "lambda_1",
    "norm2.weight": "layernorm_after.weight",
    "norm2.bias": "layernorm_after.bias",
    "mlp.fc1.weight": "mlp.fc1.weight",
    "mlp.fc1.bias": "mlp.fc1.bias",
    "mlp.fc2.weight": "mlp.fc2.weight",
    "mlp.fc2.bias": "mlp.fc2.bias",
    "ls2": "lambda_2",
}
HF_PROJECTOR = {
    "vision.projector.norm.weight": "layer_norm.weight",
    "vision.projector.norm.bias": "layer_norm.bias",
    "vision.projector.fc1.weight": "linear_1.weight",
    "vision.projector.fc1.bias": "linear_1.bias",
    "vision.projector.fc2.weight": "linear_2.weight",
    "vision.projector.fc2.bias": "linear_2.bias",
}


def _hf_vision_config(cfg):
    v = cfg.vision
    return transformers.InternVLVisionConfig(
        hidden_size=v.hidden, num_hidden_layers=v.layers, num_attention_heads=v.heads, intermediate_size=v.mlp,
        image_size=v.image_size, patch_size=v.patch_size, attention_bias=v.qkv_bias, layer_norm_eps=v.norm_eps,
        use_mean_pooling=True,  # InternVL2 has no post-norm; -hf models it as use_mean_pooling -> Identity
        hidden_act="gelu",
    )


def _load_vision(hf_vision, ours: LinkVLA):
    sd = ours.state_dict()
    with torch.no_grad():
        for p in hf_vision.parameters():
            p.copy_(torch.randn_like(p) * 0.2)  # overwrite HF's init; ls1/ls2 random too
        hsd = hf_vision.state_dict()
        mapped = set()
        for ours_key, theirs in HF_VISION_GLOBAL.items():
            sd[ours_key].copy_(hsd[theirs]); mapped.add(theirs)
        for i in range(ours.cfg.vision.layers):
            for ours_key, theirs in HF_VISION_LAYER.items():
                keys = (theirs,) if isinstance(theirs, str) else theirs
                keys = [f"encoder.layer.{i}.{k}" for k in keys]
                sd[f"vision.encoder.blocks.{i}.{ours_key}"].copy_(torch.cat([hsd[k] for k in keys]))
                mapped.update(keys)
    assert mapped == set(hsd), f"unmapped HF keys: {sorted(set(hsd) - mapped)}"


@pytest.fixture(scope="module")
def models():
    cfg = preset("tiny")
    torch.manual_seed(0)
    hf = transformers.InternVLVisionModel(_hf_vision_config(cfg)).eval()
    ours = init_weights(LinkVLA(cfg), seed=5).eval()
    _load_vision(hf, ours)
    return hf, ours


@torch.no_grad()
@pytest.mark.parametrize("side", [112, 140])  # 140: another tile size, so the position embedding is interpolated
def test_vision_encoder_matches_transformers(models, side):
    hf, ours = models
    pixels = torch.randn(2, 3, side, side, generator=torch.Generator().manual_seed(side))
    ref = hf(pixel_values=pixels).last_hidden_state
    got = ours.vision.encoder(pixels)
    assert got.shape == (2, 1 + (side // 14) ** 2, ours.cfg.vision.hidden)
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=1e-5)


@torch.no_grad()
def test_image_embeddings_match_internvl_get_image_features(models):
    """Pixel shuffle and mlp1 against InternVLModel.get_image_features on the same vision weights."""
    hf_vision, ours = models
    cfg = ours.cfg
    lc = cfg.language
    full_cfg = transformers.InternVLConfig(
        vision_config=_hf_vision_config(cfg).to_dict(),
        text_config=transformers.Qwen2Config(vocab_size=64, hidden_size=lc.hidden, intermediate_size=32,
                                             num_hidden_layers=1, num_attention_heads=lc.heads,
                                             num_key_value_heads=lc.kv_heads).to_dict(),
        downsample_ratio=0.5, vision_feature_layer=-1, vision_feature_select_strategy="default",
    )
    hf = transformers.InternVLModel(full_cfg).eval()
    hf.vision_tower.load_state_dict(hf_vision.state_dict())
    sd = ours.state_dict()
    for ours_key, theirs in HF_PROJECTOR.items():
        getattr(hf.multi_modal_projector, theirs.split(".")[0]).get_parameter(theirs.split(".")[1]).copy_(sd[ours_key])
    pixels = torch.randn(2, 3, 112, 112, generator=torch.Generator().manual_seed(7))
    ref = hf.get_image_features(pixel_values=pixels, vision_feature_layer=-1, vision_feature_select_strategy="default")
    ref = ref.pooler_output if hasattr(ref, "pooler_output") else ref
    got = ours.vision(pixels)  # (N*S, A)
    assert got.shape == (2 * cfg.tokens_per_tile, lc.hidden)
    torch.testing.assert_close(got, ref.reshape(-1, lc.hidden), atol=1e-5, rtol=1e-5)


def test_training_attention_is_the_written_out_attention(models):
    """Training may run the vision attention through torch's fused kernel (fuse_training_attention, in
    train() mode); export traces the written-out form (eval()): same outputs and gradients."""
    _, ours = models
    pixels = torch.randn(2, 3, 112, 112, generator=torch.Generator().manual_seed(9))
    results = []
    ours.fuse_training_attention()
    try:
        for train in (True, False):
            x = pixels.clone().requires_grad_()
            out = ours.train(train).vision.encoder(x)
            (out * torch.linspace(-1, 1, out.shape[-1])).sum().backward()
            results.append((out.detach(), x.grad))
    finally:
        ours.fuse_training_attention(False).eval()
    for fused, written in zip(*results, strict=True):
        torch.testing.assert_close(fused, written, atol=1e-5, rtol=1e-5)
