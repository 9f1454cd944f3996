"""The training pool: ordinary scenes by seed, then extra scenes, each frame preprocessed as the runtime does."""

import sys

import numpy as np
import pytest
import torch
from linkvla.core.codebook import ActionCodebook
from linkvla.export.config import preset
from linkvla.runtime.preprocess import preprocess
from linkvla.sim.render import draw, render
from linkvla.sim.scene import sample_scene
from linkvla.sim.seeds import HELD_OUT_SEED, hazard_training_scenes, recovery_training_scenes
from linkvla.sim.world_views import world_training_views
from linkvla.train.data import NO_LABEL, HazardSearch, build_pool, image_spec
from linkvla.train.grounding import GroundingHead, token_labels
from linkvla.train.loop import TrainConfig
from linkvla.train.sequences import SequenceOptions


def test_pool_holds_the_seeds_then_the_extra_scenes():
    cfg = preset("tiny")
    extra = hazard_training_scenes(1)
    pool = build_pool(cfg, range(3), extra=extra)
    assert [s.seed for s in pool.scenes] == [0, 1, 2, *(s.seed for s in extra)]
    assert pool.scenes[0].mode == sample_scene(0).mode and pool.scenes[3].mode == "none"
    want = preprocess(render(extra[-1]), image_spec(cfg)).astype(np.float16)
    np.testing.assert_array_equal(pool.tiles[-1], want)
    np.testing.assert_array_equal(pool.labels[-1], token_labels(extra[-1], image_spec(cfg), cfg.vision.patch_size))


def test_pool_holds_the_recovery_views_between_the_seeds_and_the_extra_scenes():
    cfg = preset("tiny")
    views, extra = recovery_training_scenes(2), hazard_training_scenes(1)
    pool = build_pool(cfg, range(2), extra=extra, also=views)
    assert [s.seed for s in pool.scenes] == [0, 1, *(s.seed for s in views), *(s.seed for s in extra)]
    assert pool.scenes[2].pose == views[0].pose != (0.0, 0.0)
    np.testing.assert_array_equal(pool.tiles[3], preprocess(render(views[1]), image_spec(cfg)).astype(np.float16))


def test_the_free_road_speed_is_part_of_the_recipe_and_reaches_the_pool():
    assert TrainConfig().free_speed == 0.0 and TrainConfig().scene_free_speed is None
    assert TrainConfig(free_speed=8.0).recipe()["free_speed"] == 8.0 != TrainConfig().recipe()["free_speed"]
    old = {k: v for k, v in TrainConfig().to_dict().items() if k != "free_speed"}  # a run saved before the field
    assert TrainConfig.from_dict(old).free_speed == 0.0
    with pytest.raises(ValueError, match="free_speed is 0"):
        TrainConfig(free_speed=-1.0)
    cfg = preset("tiny")
    pool = build_pool(cfg, range(2), free_speed=8.0, also=recovery_training_scenes(1, free_speed=8.0))
    assert [s.free_speed for s in pool.scenes] == [8.0, 8.0, 8.0]
    assert [s.speed for s in pool.scenes[:2]] == [sample_scene(i, free_speed=8.0).speed for i in range(2)]
    np.testing.assert_array_equal(pool.tiles[1], preprocess(render(sample_scene(1, free_speed=8.0)), image_spec(cfg))
                                  .astype(np.float16))


def test_recovery_is_part_of_the_recipe():
    assert TrainConfig(scenes=10, hazards=3, recovery=4, world_views=0).pool_size == 20
    assert TrainConfig(recovery=500).recipe()["recovery"] == 500 and TrainConfig().recovery == 0
    old = {k: v for k, v in TrainConfig().to_dict().items() if k != "recovery"}  # a run saved before the field
    assert TrainConfig.from_dict(old).recovery == 0
    with pytest.raises(ValueError, match="recovery must be >= 0"):
        TrainConfig(recovery=-1)
    with pytest.raises(ValueError, match="recovery_crawl is a share"):
        TrainConfig(recovery_crawl=1.5)
    assert TrainConfig(recovery_crawl=0.0).recipe() != TrainConfig().recipe()
    with pytest.raises(ValueError, match="scenes <= 400000"):
        TrainConfig(scenes=400_001, recovery=1)


def test_pool_refuses_held_out_scenes():
    with pytest.raises(ValueError, match="below 1000000"):
        build_pool(preset("tiny"), range(2), extra=[sample_scene(HELD_OUT_SEED, "none")])


def test_hazards_are_part_of_the_recipe():
    assert TrainConfig(scenes=10, hazards=3, world_views=0).pool_size == 16
    assert TrainConfig(hazards=3).recipe()["hazards"] == 3
    old = {k: v for k, v in TrainConfig().to_dict().items() if k != "hazards"}  # a run saved before the field
    assert TrainConfig.from_dict(old).hazards == 0 and TrainConfig.from_dict(TrainConfig().to_dict()).hazards == 2000
    with pytest.raises(ValueError, match="hazards must be >= 0"):
        TrainConfig(hazards=-1)


def test_grounding_is_part_of_the_recipe():
    """A run saved before the grounding term trained without it; a run without it has no head to train."""
    old = TrainConfig().to_dict()
    old["loss"] = {k: v for k, v in old["loss"].items() if not k.startswith("grounding")}
    assert TrainConfig.from_dict(old).loss.grounding_weight == 0.0
    assert TrainConfig.from_dict(TrainConfig().to_dict()).loss.grounding_weight == 1.0


def test_redream_is_part_of_the_recipe():
    """A run saved before redreamed captions trained on the scenes' own trajectories: resuming it must too."""
    old = TrainConfig().to_dict()
    old["sequences"] = {k: v for k, v in old["sequences"].items() if k != "p_redream"}
    assert TrainConfig.from_dict(old).sequences.p_redream == 0.0
    redreamed = TrainConfig(sequences=SequenceOptions(p_redream=0.5))
    assert TrainConfig.from_dict(redreamed.to_dict()).sequences.p_redream == 0.5
    assert redreamed.recipe() != TrainConfig().recipe()  # it decides the weights


def test_threads_draw_the_pool_one_thread_draws():
    cfg, extra = preset("tiny"), hazard_training_scenes(1)
    drawn = []
    one, two = build_pool(cfg, range(5), extra=extra), build_pool(cfg, range(5), drawn.append, extra, workers=2)
    assert [s.seed for s in two.scenes] == [s.seed for s in one.scenes] and sum(drawn) == 7
    np.testing.assert_array_equal(two.tiles, one.tiles)
    np.testing.assert_array_equal(two.labels, one.labels)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        build_pool(cfg, range(2), workers=0)


def test_a_hazard_search_in_a_child_gives_the_pool_a_list_gives():
    """linkvla-train searches the hazard scenes in a child Python while the seeds' scenes render."""
    cfg, extra = preset("tiny"), hazard_training_scenes(1)
    drawn = []
    listed = build_pool(cfg, range(3), extra=extra)
    with HazardSearch(1) as search:
        searched = build_pool(cfg, range(3), drawn.append, search)
    assert [s.seed for s in searched.scenes] == [s.seed for s in listed.scenes] and sum(drawn) == 5
    np.testing.assert_array_equal(searched.tiles, listed.tiles)
    np.testing.assert_array_equal(searched.labels, listed.labels)


def test_a_failed_hazard_search_says_so(monkeypatch):
    with monkeypatch.context() as m:
        m.setattr(sys, "path", ["/nonexistent"])  # the child resolves imports as this process does: here, hardly at all
        search = HazardSearch(1)
    with search, pytest.raises(RuntimeError, match="(?s)hazard-scene search .* failed:.*No module named"):
        search.result()
    with pytest.raises(ValueError, match="per_hazard must be >= 1"):
        HazardSearch(0)


def _fits(points: np.ndarray) -> bool:
    return not ActionCodebook().encode(points, report=True).n_clamped


def test_pool_holds_the_world_views_after_the_recovery_views_drawn_as_the_loop_draws_them():
    cfg = preset("tiny")
    views, extra = world_training_views(2, _fits), hazard_training_scenes(1)
    pool = build_pool(cfg, range(2), extra=extra, also=recovery_training_scenes(1), views=views)
    assert all(a is b for a, b in zip(pool.scenes[3:5], views, strict=True)) and len(pool.scenes) == 2 + 1 + 2 + len(extra)
    np.testing.assert_array_equal(pool.tiles[4], preprocess(draw(views[1].view), image_spec(cfg)).astype(np.float16))
    assert (pool.labels[3:5] == NO_LABEL).all() and (pool.labels[:3] >= 0).all()


def test_a_world_views_tokens_are_left_out_of_the_grounding_term():
    head = GroundingHead(8, weight=3.0)
    x = torch.randn(12, 8)
    y = torch.randint(0, 5, (2, 6))
    unlabelled = torch.cat([y[:1], torch.full((1, 6), NO_LABEL)])
    torch.testing.assert_close(head.loss(x, unlabelled, 12), head.loss(x[:6], y[:1], 12))


def test_world_views_are_part_of_the_recipe():
    assert TrainConfig().world_views == 4000 and TrainConfig(scenes=10, hazards=3, world_views=4).pool_size == 20
    assert TrainConfig(world_views=500).recipe()["world_views"] == 500
    old = {k: v for k, v in TrainConfig().to_dict().items() if k != "world_views"}  # a run saved before the field
    assert TrainConfig.from_dict(old).world_views == 0
    with pytest.raises(ValueError, match="world_views must be >= 0"):
        TrainConfig(world_views=-1)


def test_the_world_views_speed_dreams_are_part_of_the_recipe():
    assert TrainConfig().world_dreams == 1.0 and TrainConfig(world_views=500, world_dreams=0.5).recipe()["world_dreams"] == 0.5
    old = {k: v for k, v in TrainConfig().to_dict().items() if k != "world_dreams"}  # a run saved before the field
    assert TrainConfig.from_dict(old).world_dreams == 0.0
    with pytest.raises(ValueError, match="world_dreams is a probability"):
        TrainConfig(world_dreams=1.5)


def test_the_world_views_drive_offs_are_part_of_the_recipe():
    assert TrainConfig().world_drive_offs == 0.05
    assert TrainConfig(world_views=500, world_drive_offs=0.25).recipe()["world_drive_offs"] == 0.25
    old = {k: v for k, v in TrainConfig().to_dict().items() if k != "world_drive_offs"}  # a run saved before the field
    assert TrainConfig.from_dict(old).world_drive_offs == 0.0
    with pytest.raises(ValueError, match="world_drive_offs is a probability"):
        TrainConfig(world_drive_offs=-0.5)
