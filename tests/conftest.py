"""Shared fixtures: small models built from fixed seeds; nothing is downloaded."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="session")
def tiny_tokenizer():
    from linkvla.core.embedded import TINY_TOKENIZER
    from linkvla.runtime import load_tokenizer

    return load_tokenizer(TINY_TOKENIZER)


@pytest.fixture(scope="session")
def tiny_model():
    from linkvla.export import LinkVLA, init_weights, preset

    # std 0.2 rather than 0.02: larger logit gaps, so argmax comparisons test the model, not rounding
    return init_weights(LinkVLA(preset("tiny")), seed=1, std=0.2).eval()


@pytest.fixture(scope="session")
def graph_cache(tmp_path_factory):
    """One graph cache (export/graph_cache.py) for the session: the default model's graphs are traced once."""
    return tmp_path_factory.mktemp("graph-cache")


@pytest.fixture(scope="session")
def bundles(tmp_path_factory, graph_cache):
    """Bundles of the embedded default model, float32, int8 and int4, built once per test session."""
    from linkvla.export.bundle import write_bundle
    from linkvla.export.check import check_golden_into_manifest
    from linkvla.export.default_checkpoint import default_model, default_source

    model, tok = default_model()
    out = {}
    for recipe in ("float32", "int8", "int4"):
        path = write_bundle(model, tok, tmp_path_factory.mktemp("bundle") / recipe, recipe=recipe, source=default_source(),
                            graph_cache=graph_cache)
        check_golden_into_manifest(path)
        out[recipe] = path
    return out


@pytest.fixture()
def rng():
    return np.random.default_rng(0)
