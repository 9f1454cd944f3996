"""Chunked prefill: the same causal attention over the same cache, so float32 gives the one-call result."""

from __future__ import annotations

import numpy as np
import pytest
from linkvla.runtime import Engine, build_prompt
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.phases import MIN_PREFILL_CHUNK, Phases, chunk_bounds, session_options
from linkvla.runtime.preprocess import preprocess
from linkvla.sim.render import road_frame


@pytest.mark.parametrize("t, chunk, edges", [
    (556, 288, [0, 288, 556]),  # the real-size 2-tile prompt: two calls
    (40, None, [0, 40]),
    (40, 40, [0, 40]),
    (40, 16, [0, 16, 32, 40]),
    (33, 16, [0, 16, 33]),  # a 1-token tail joins the chunk before it: every call has >= 2 tokens
    (17, 16, [0, 17]),
])
def test_chunk_bounds_by_hand(t, chunk, edges):
    assert chunk_bounds(t, chunk) == edges


def test_a_chunk_shorter_than_the_minimum_is_refused(bundles):
    with pytest.raises(ValueError, match=f">= {MIN_PREFILL_CHUNK} tokens or None"):
        Phases(Bundle.open(bundles["float32"]), prefill_chunk=8)


def test_a_spinning_pool_stops_when_its_run_returns():
    # a pool left spinning after its run takes the cores from the next phase's session (session_options)
    so = session_options(2)
    assert so.get_session_config_entry("session.intra_op.allow_spinning") == "1"
    assert so.get_session_config_entry("session.force_spinning_stop") == "1"
    with pytest.raises(ValueError, match="spin must be one of"):
        session_options(2, spin="always")


@pytest.fixture(scope="module")
def prompt_case(bundles):
    engine = Engine.load(bundles["float32"])
    prompt = build_prompt(engine.tokenizer, engine.layout, engine.codebook, n_image_tokens=engine.n_image_tokens,
                          speed=6.0, target=np.array([[30.0, -2.0]]), instruction="go faster")
    pixels = preprocess(road_frame(0.002), engine.image_spec)
    return engine.phases.encode_image(pixels), prompt


@pytest.mark.parametrize("decoder", ["unified", "split"])
def test_chunked_prefill_equals_one_call_in_float32(bundles, prompt_case, decoder):
    image, prompt = prompt_case
    ids, positions = prompt.ids, prompt.image_positions
    one = Phases(Bundle.open(bundles["float32"]), decoder=decoder, prefill_chunk=None)
    chunked = Phases(Bundle.open(bundles["float32"]), decoder=decoder, prefill_chunk=MIN_PREFILL_CHUNK)
    edges = chunk_bounds(len(ids), MIN_PREFILL_CHUNK)
    # the image rows must straddle a chunk edge, or the test would not test the splice per chunk
    assert any(positions.min() < e < positions.max() for e in edges), (edges, positions.min(), positions.max())
    want = one.prefill(ids, image, positions, 0, one.empty_cache())
    got = chunked.prefill(ids, image, positions, 0, chunked.empty_cache())
    for w, g in zip(want[:2], got[:2], strict=True):
        np.testing.assert_allclose(g, w, atol=1e-5, rtol=0)
    assert len(got[2]) == len(want[2])
    for w, g in zip(want[2], got[2], strict=True):
        np.testing.assert_allclose(g.numpy(), w.numpy(), atol=1e-5, rtol=0)
    c2f_one = one.c2f_after_goals(want[0], want[2], len(ids))
    c2f_chunked = chunked.c2f_after_goals(got[0], got[2], len(ids))
    np.testing.assert_array_equal(c2f_chunked.tokens, c2f_one.tokens)
