"""Shared fixtures: small models built from fixed seeds, and scripted closed-loop worlds (a straight two-lane road,
or one arc of constant curvature, and nothing on it unless a test puts it there); nothing is downloaded."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from linkvla.sim.route import build
from linkvla.sim.scene import Looks
from linkvla.sim.world import World


@pytest.fixture(scope="session")
def tiny_tokenizer():
    from linkvla.core.shipped import TINY_TOKENIZER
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
    from linkvla.export.default_model import default_model, default_source

    model, tok = default_model()
    out = {}
    for recipe in ("float32", "int8", "int4"):
        path = write_bundle(model, tok, tmp_path_factory.mktemp("bundle") / recipe, recipe=recipe, source=default_source(),
                            graph_cache=graph_cache)
        check_golden_into_manifest(path)
        out[recipe] = path
    return out


@pytest.fixture(scope="session")
def simlingo(tmp_path_factory):
    """A tiny checkpoint in SimLingo's published layout (tests/export/simlingo_layout.py, which imports nothing of
    linkvla) and its float32, int8 and int4 bundles, exported once per session: .checkpoint, .base, .tree (the module
    tree the checkpoint was saved from, for oracles), .bundles."""
    from linkvla.apps.export import main as export_main

    if "simlingo_layout" not in sys.modules:  # tests/export is not on sys.path for the other folders' tests
        spec = importlib.util.spec_from_file_location("simlingo_layout", Path(__file__).parent / "export" / "simlingo_layout.py")
        sys.modules["simlingo_layout"] = module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    root = tmp_path_factory.mktemp("simlingo")
    ckpt, base, tree = sys.modules["simlingo_layout"].write_layout(root)
    bundles = {}
    for recipe in ("float32", "int8", "int4"):
        bundles[recipe] = root / f"bundle-{recipe}"
        assert export_main([str(ckpt), "--base", str(base), "--quantize", recipe, "-o", str(bundles[recipe])]) == 0
    return SimpleNamespace(checkpoint=ckpt, base=base, tree=tree, bundles=bundles)


@pytest.fixture()
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def straight_world():
    def make(length: float = 150.0, cruise: float = 8.0, **things) -> World:
        looks = Looks(sky=(230, 200, 160), grass=(60, 120, 70), asphalt=90, marking=(235, 235, 235), noise=0.0)
        kw = {"cars": [], "props": [], "stops": [], "orders": [], **things}
        return World(seed=0, route=build([(length, 0.0, 0.0)], n_lanes=2, length=length), looks=looks, cruise=cruise,
                     start_lane=0, **kw)
    return make


@pytest.fixture
def arc_world():
    def make(kappa: float, start_lane: int = 1, length: float = 200.0, cruise: float = 8.0, **things) -> World:
        looks = Looks(sky=(230, 200, 160), grass=(60, 120, 70), asphalt=90, marking=(235, 235, 235), noise=0.0)
        kw = {"cars": [], "props": [], "stops": [], "orders": [], **things}
        return World(seed=0, route=build([(length, kappa, kappa)], n_lanes=2, length=length), looks=looks,
                     cruise=cruise, start_lane=start_lane, **kw)
    return make
