"""Instructions, captions and commentary read back to their family."""

import numpy as np
import pytest
from linkvla.sim.language import FAMILIES, caption, commentary, corpus, family_of, instruction, lane_side
from linkvla.sim.scene import MODES, sample_scene


@pytest.mark.parametrize("mode", MODES)
def test_every_paraphrase_and_caption_names_its_family(mode):
    for seed in range(12):
        s = sample_scene(seed, mode)
        texts = [caption(s)] + ([] if mode == "none" else [instruction(s, np.random.default_rng(k)) for k in range(8)])
        for t in texts:
            assert family_of(t) == mode, t
            if mode == "lane_change":
                assert lane_side(t) == s.direction
        assert "{" not in " ".join(texts) + commentary(s)


def test_instruction_details_and_none():
    s = sample_scene(0, "target_speed")
    assert f"{s.target_speed:.0f} m/s" in instruction(s)
    o = sample_scene(0, "objects")
    obj = o.objects[o.target_object]
    assert f"{obj.color} {obj.kind}" in caption(o)
    assert instruction(sample_scene(0, "none")) is None
    assert family_of("sing a song") is None


def test_commentary_gives_the_reason():
    scenes = [sample_scene(i, "none") for i in range(300)]
    stop = next(s for s in scenes if s.stop_line is not None)
    assert commentary(stop) == "Follow the road. Stop at the stop line."
    clear = next(s for s in scenes if s.stop_line is None and s.lead is None)
    assert "since the road is clear" in commentary(clear)
    assert commentary(sample_scene(0, "faster")).endswith("Accelerate because of the instruction.")


def test_corpus_covers_every_family():
    words = corpus()
    assert all(any(family_of(w) == f for w in words) for f in FAMILIES)
