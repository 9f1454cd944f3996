"""The torch C2F and AR plans against naive, cache-free re-implementations of the same sequences."""

import numpy as np
import pytest
import torch
from linkvla.export import generate_ar, generate_c2f
from linkvla.export.qwen2_decoder import block_mask, causal_mask
from linkvla.runtime import build_prompt, coarse_trajectory


def test_masks_by_hand():
    # 3 new tokens after 2 cached ones: row i sees columns 0..2+i
    expect = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 0], [1, 1, 1, 1, 1]], dtype=torch.bool)
    assert torch.equal(causal_mask(3, 2)[0, 0], expect)
    assert causal_mask(3, 2).shape == (1, 1, 3, 5)
    assert torch.equal(block_mask(2, 3)[0, 0], torch.ones(2, 5, dtype=torch.bool))


def _prompt(model, tok, seed):
    r = np.random.default_rng(seed)
    return build_prompt(
        tok, model.layout, model.codebook, n_image_tokens=model.cfg.tiles_per_frame * model.cfg.tokens_per_tile,
        speed=float(r.uniform(0, 15)), target=np.array([[r.uniform(5, 45), r.uniform(-10, 10)]]),
        instruction=["go faster", None, "change to the left lane"][seed % 3],
    )


def _pixels(model, seed):
    side = model.cfg.vision.image_size
    return torch.randn(model.cfg.tiles_per_frame, 3, side, side, generator=torch.Generator().manual_seed(seed))


@torch.no_grad()
def _full_pass(model, embeds, mask):
    t = embeds.shape[1]
    hidden, _ = model.decoder(embeds, torch.arange(t)[None], mask, model.decoder.empty_cache(1))
    return model.action_logits(hidden[0])


@torch.no_grad()
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_c2f_equals_one_uncached_pass_with_the_block_mask(tiny_model, tiny_tokenizer, seed):
    m, cb = tiny_model, tiny_model.codebook
    prompt, pixels = _prompt(m, tiny_tokenizer, seed), _pixels(m, seed)
    plan = generate_c2f(m, pixels, prompt)
    t, n = len(prompt.ids), m.cfg.n_actions
    ids = torch.from_numpy(prompt.ids)[None]
    prefix = m.embed_prompt(ids, m.vision(pixels), torch.from_numpy(prompt.image_positions))
    # endpoints: argmax at the two goal positions of a plain causal pass
    ends = _full_pass(m, prefix, causal_mask(t, 0))[-2:].argmax(-1).numpy()
    np.testing.assert_array_equal(plan.endpoints, ends)
    path_end, speed_end = cb.decode(ends)
    coarse = cb.encode(np.concatenate([coarse_trajectory(path_end, 20), coarse_trajectory(speed_end, 10)]))
    np.testing.assert_array_equal(plan.coarse, coarse)
    assert plan.coarse[19] == ends[0] and plan.coarse[29] == ends[1]  # the last coarse point is the endpoint
    # refinement: prefix causal, the 30 coarse rows see everything (written out, not via block_mask)
    mask = torch.zeros(t + n, t + n, dtype=torch.bool)
    mask[:t, :t] = torch.tril(torch.ones(t, t, dtype=torch.bool))
    mask[t:, :] = True
    embeds = torch.cat([prefix, m.embed(torch.from_numpy(m.layout.action_ids(coarse))[None])], dim=1)
    refined = _full_pass(m, embeds, mask[None, None])[t:].argmax(-1).numpy()
    np.testing.assert_array_equal(plan.tokens, refined)
    path, speed = m.schedule.waypoints(m.codebook, plan.tokens)
    assert path.shape == (20, 2) and speed.shape == (10, 2)


@torch.no_grad()
@pytest.mark.parametrize("seed", [0, 1])
def test_ar_equals_rerunning_the_whole_sequence_for_every_token(tiny_model, tiny_tokenizer, seed):
    """SimLingo's reference inference re-runs the model per token; the KV-cached plan must agree."""
    m = tiny_model
    prompt, pixels = _prompt(m, tiny_tokenizer, seed), _pixels(m, seed)
    plan = generate_ar(m, pixels, prompt)
    ids = torch.from_numpy(prompt.ids)[None]
    prefix = m.embed_prompt(ids, m.vision(pixels), torch.from_numpy(prompt.image_positions))
    ends = _full_pass(m, prefix, causal_mask(prefix.shape[1], 0))[-2:].argmax(-1).numpy()
    seq = list(ends)  # the endpoints are fed first, then p_1.. p_19, s_1..s_9 one by one
    generated = []
    while len(generated) < 28:
        embeds = torch.cat([prefix, m.embed(torch.from_numpy(m.layout.action_ids(np.array(seq)))[None])], dim=1)
        nxt = int(_full_pass(m, embeds, causal_mask(embeds.shape[1], 0))[-1].argmax())
        generated.append(nxt)
        seq.append(nxt)
    expect = generated[:19] + [ends[0]] + generated[19:] + [ends[1]]
    np.testing.assert_array_equal(plan.tokens, expect)
    assert len(set(plan.tokens.tolist())) > 5  # a random model still produces varied tokens: the test has teeth


def test_prompt_without_goal_tokens_is_refused(tiny_model, tiny_tokenizer):
    prompt = build_prompt(tiny_tokenizer, tiny_model.layout, tiny_model.codebook, n_image_tokens=32, speed=3.0,
                          command="go straight", goals=False)
    with pytest.raises(ValueError, match="path-goal and waypoint-goal"):
        generate_c2f(tiny_model, _pixels(tiny_model, 0), prompt)
