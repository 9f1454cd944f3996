"""The open-loop evaluation's parts: held-out seeds, the caption counts (linkvla-eval end to end:
tests/apps/test_linkvla_eval.py)."""

from types import SimpleNamespace

from linkvla.sim.evaluate import explain_accuracy
from linkvla.sim.scene import MODES
from linkvla.sim.seeds import HELD_OUT_SEED, held_out


def test_held_out_seeds_and_modes():
    scenes = held_out(3)
    assert [s.mode for s in scenes] == [m for m in MODES for _ in range(3)]
    assert min(s.seed for s in scenes) >= HELD_OUT_SEED
    assert len({s.seed for s in scenes}) == len(scenes)

class _Captions:
    """An engine whose captions are given in the order they will be asked for, one per captioned scene: a
    caption asked for a scene that should not be captioned shifts every later one and exhausts the list."""

    def __init__(self, texts: list[str]):
        self.texts = iter(texts)

    def explain(self, frame, **_):
        return SimpleNamespace(text=next(self.texts))


def test_explain_counts_hits_and_what_the_misses_name():
    """By hand: 4 target speeds, 2 right, 1 read as faster, 1 naming no family; 2 lane changes, the wrong
    side once; the "none" scene is not captioned."""
    ts, lc, none = (held_out(n, (mode,)) for n, mode in ((4, "target_speed"), (2, "lane_change"), (1, "none")))
    other = {"left": "right", "right": "left"}
    texts = ["Drive at 7 m/s.", "Drive at 3 m/s.", "Drive faster.", "Hmm.",
             f"Change to the {lc[0].direction} lane.", f"Change to the {other[lc[1].direction]} lane."]
    scenes = none + ts + lc
    out = explain_accuracy(_Captions(texts), scenes, [None] * len(scenes))
    assert out["accuracy"] == {"target_speed": 50.0, "lane_change": 50.0} and out["mean_accuracy"] == 50.0
    assert out["missed"] == {"target_speed": {"faster": 1, "no family": 1}, "lane_change": {"lane_change, wrong side": 1}}
    assert out["examples"] == {"target_speed": "Drive at 7 m/s.", "lane_change": texts[4]}
