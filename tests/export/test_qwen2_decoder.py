"""Our Qwen2 decoder against transformers.Qwen2ForCausalLM, weights moved through the production importer."""

import pytest
import torch

transformers = pytest.importorskip("transformers")
pytestmark = pytest.mark.filterwarnings("ignore:`past_key_values` is deprecated:FutureWarning")

from linkvla.export import LinkVLA, init_weights, preset  # noqa: E402
from linkvla.export.checkpoint import convert_internvl_state, to_internvl_state  # noqa: E402


@pytest.fixture(scope="module")
def pair():
    cfg = preset("tiny")
    lc = cfg.language
    hf_cfg = transformers.Qwen2Config(
        vocab_size=lc.text_vocab, hidden_size=lc.hidden, intermediate_size=lc.intermediate,
        num_hidden_layers=lc.layers, num_attention_heads=lc.heads, num_key_value_heads=lc.kv_heads,
        rms_norm_eps=lc.rms_eps, rope_parameters={"rope_type": "default", "rope_theta": lc.rope_theta},
        tie_word_embeddings=False, use_sliding_window=False,
    )
    hf_cfg._attn_implementation = "eager"
    torch.manual_seed(0)
    hf = transformers.Qwen2ForCausalLM(hf_cfg).eval()
    with torch.no_grad():  # random biases and norms too, so a dropped term cannot hide
        for name, p in hf.named_parameters():
            if name.endswith("bias") or "norm" in name:
                p.normal_(0.0 if name.endswith("bias") else 1.0, 0.1)
    # An InternVL checkpoint = our random vision tower + the HF language model under `language_model.`
    ref = to_internvl_state(init_weights(LinkVLA(cfg), seed=3), dtype=torch.float32)
    state = {k: v for k, v in ref.items() if not k.startswith("language_model.")}
    state.update({f"language_model.{k}": v for k, v in hf.state_dict().items()})
    ours = LinkVLA(cfg)
    ours.load_state_dict(convert_internvl_state(state, cfg), strict=True)
    return hf, ours.eval()


def _cache_tensors(cache, i):
    layer = cache.layers[i]
    return layer.keys, layer.values


@torch.no_grad()
def test_logits_and_cache_match_without_past(pair):
    hf, ours = pair
    ids = torch.randint(0, ours.cfg.language.text_vocab, (2, 13), generator=torch.Generator().manual_seed(1))
    out = hf(input_ids=ids, use_cache=True)
    hidden, present = ours.run(ours.embed(ids), 0, ours.decoder.empty_cache(2))
    torch.testing.assert_close(ours.text_logits(hidden)[..., : ours.cfg.language.text_vocab], out.logits, atol=1e-5, rtol=1e-5)
    for i, (k, v) in enumerate(present):
        hk, hv = _cache_tensors(out.past_key_values, i)
        torch.testing.assert_close(k, hk, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(v, hv, atol=1e-5, rtol=1e-5)


@torch.no_grad()
@pytest.mark.parametrize("chunk", [1, 5])
def test_logits_and_cache_match_with_past(pair, chunk):
    hf, ours = pair
    gen = torch.Generator().manual_seed(2)
    first = torch.randint(0, ours.cfg.language.text_vocab, (1, 9), generator=gen)
    second = torch.randint(0, ours.cfg.language.text_vocab, (1, chunk), generator=gen)
    out1 = hf(input_ids=first, use_cache=True)
    out2 = hf(input_ids=second, past_key_values=out1.past_key_values, use_cache=True)
    _, cache = ours.run(ours.embed(first), 0, ours.decoder.empty_cache(1))
    hidden, present = ours.run(ours.embed(second), 9, cache)
    torch.testing.assert_close(ours.text_logits(hidden)[..., : ours.cfg.language.text_vocab], out2.logits, atol=1e-5, rtol=1e-5)
    for i, (k, v) in enumerate(present):
        assert k.shape == (1, ours.cfg.language.kv_heads, 9 + chunk, ours.cfg.language.head_dim)
        hk, hv = _cache_tensors(out2.past_key_values, i)
        torch.testing.assert_close(k, hk, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(v, hv, atol=1e-5, rtol=1e-5)


@torch.no_grad()
def test_action_logits_are_the_action_slice_of_the_full_head(tiny_model):
    hidden = torch.randn(3, tiny_model.cfg.language.hidden)
    full = tiny_model.text_logits(hidden)
    lay = tiny_model.layout
    torch.testing.assert_close(tiny_model.action_logits(hidden), full[:, lay.action_start : lay.action_stop])


def test_training_attention_is_the_written_out_attention(pair):
    """Training may run the decoder's attention through torch's fused kernel (fuse_training_attention, in
    train() mode); export and these parity tests trace the written-out form (eval()). Same outputs and gradients, on a mask with a
    row that sees nothing (padding, as sequence_mask makes): that row's output differs between the two,
    and training never reads it, so the loss here leaves it out too."""
    _, ours = pair
    gen = torch.Generator().manual_seed(4)
    embeds = torch.randn(2, 7, ours.cfg.language.hidden, generator=gen)
    positions = torch.arange(7).expand(2, 7)
    mask = torch.rand(2, 1, 7, 7, generator=gen) > 0.4
    mask[0, 0, 3], mask[0, 0, :, 3] = False, False  # padding: sees nothing and is seen by nothing
    results = []
    ours.fuse_training_attention()
    try:
        for train in (True, False):
            x = embeds.clone().requires_grad_()
            hidden, present = ours.train(train).decoder(x, positions, mask, ours.decoder.empty_cache(2))
            read = torch.ones(2, 7, 1)
            read[0, 3] = 0.0
            (read * hidden * torch.linspace(-1, 1, hidden.shape[-1])).sum().backward()
            results.append(((read * hidden).detach(), x.grad, present[-1][1].detach()))
    finally:
        ours.fuse_training_attention(False).eval()
    for fused, written in zip(*results, strict=True):
        torch.testing.assert_close(fused, written, atol=1e-5, rtol=1e-5)
