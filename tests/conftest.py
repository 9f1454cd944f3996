"""Shared fixtures: small models built from fixed seeds; nothing is downloaded."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="session")
def tiny_tokenizer():
    from linkvla.export.tokenizer import TINY_TOKENIZER
    from linkvla.runtime import load_tokenizer

    return load_tokenizer(TINY_TOKENIZER)


@pytest.fixture(scope="session")
def tiny_model():
    from linkvla.export import LinkVLA, init_weights, preset

    # std 0.2 rather than 0.02: larger logit gaps, so argmax comparisons test the model, not rounding
    return init_weights(LinkVLA(preset("tiny")), seed=1, std=0.2).eval()


@pytest.fixture()
def rng():
    return np.random.default_rng(0)
