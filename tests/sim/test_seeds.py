"""Which seeds serve what: the scene-reaction sets, held out and for training, test what they claim."""

import numpy as np
import pytest
from linkvla.core.codebook import ActionCodebook
from linkvla.sim.metrics import constant_speed, reaction, reaction_needed
from linkvla.sim.scene import Trajectory, expert_accel
from linkvla.sim.seeds import (
    HAZARD_TRAIN_SEED,
    HELD_OUT_SEED,
    REACTION_OFFSET,
    REACTIONS,
    _needing_reaction,
    eval_seed,
    hazard_training_scenes,
    held_out,
    reaction_scenes,
)


def test_reaction_scenes_test_the_hazard_the_expert_passes():
    scenes = reaction_scenes(6)
    assert len(scenes) == 12 and all(s.mode == "none" for s in scenes)
    assert [reaction_needed(s) for s in scenes] == [(h,) for h in REACTIONS for _ in range(6)]
    assert min(s.seed for s in scenes) >= eval_seed("none", REACTION_OFFSET)
    assert not {s.seed for s in scenes} & {s.seed for s in held_out(50)}
    cb = ActionCodebook()
    for s in scenes:
        (h,) = reaction_needed(s)
        tokenised = Trajectory(cb.decode(cb.encode(s.expert.path)), cb.decode(cb.encode(s.expert.speed)))
        assert reaction(s, s.expert)[h] and reaction(s, tokenised)[h], s.seed
        assert not reaction(s, constant_speed(s))[h]
    with pytest.raises(ValueError, match="per_mode must be"):
        held_out(REACTION_OFFSET + 1)


def test_hazard_training_scenes_are_training_seeds_of_the_same_kind():
    scenes = hazard_training_scenes(4)
    assert [reaction_needed(s) for s in scenes] == [(h,) for h in REACTIONS for _ in range(4)]
    assert all(HAZARD_TRAIN_SEED <= s.seed < HELD_OUT_SEED and s.mode == "none" for s in scenes)
    assert [s.seed for s in hazard_training_scenes(4)] == [s.seed for s in scenes]
    np.testing.assert_array_equal(hazard_training_scenes(4)[0].expert.speed, scenes[0].expert.speed)


def test_a_free_road_speed_would_not_change_a_hazard_scenes_braking():
    # why linkvla-train --free-speed keeps the hazard scenes as they are: in each, braking decides
    for s in hazard_training_scenes(40):
        assert expert_accel(s.speed, s.lead, s.stop_line, free_speed=8.0) == expert_accel(s.speed, s.lead, s.stop_line)


def test_too_few_hazard_scenes_is_an_error_that_says_so():
    with pytest.raises(ValueError, match="seeds 0..9 hold fewer than 5 scenes per hazard; ask for fewer"):
        _needing_reaction(range(10), 5, "here")
