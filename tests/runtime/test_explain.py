"""Action understanding at inference: Engine.explain against the PyTorch reference, its errors, and
linkvla-run --explain on a plan that linkvla-run wrote."""

import json

import cv2
import numpy as np
import pytest
import torch
from linkvla.apps.run import main as run_main
from linkvla.export.default_model import default_model
from linkvla.export.generate import generate_commentary
from linkvla.runtime import Engine, InputError, build_prompt
from linkvla.runtime.preprocess import preprocess
from linkvla.sim.language import family_of
from linkvla.sim.render import render
from linkvla.sim.scene import sample_scene
from linkvla.sim.seeds import HELD_OUT_SEED


@pytest.fixture(scope="module")
def engine(bundles):
    return Engine.load(bundles["float32"])


@pytest.mark.parametrize("mode", ["faster", "lane_change", "stop"])
def test_explain_equals_greedy_pytorch_caption(engine, mode):
    scene = sample_scene(HELD_OUT_SEED + 17, mode)
    frame = render(scene)
    got = engine.explain(frame, speed=scene.speed, target=scene.targets, path=scene.truth.path,
                         speed_waypoints=scene.truth.speed)
    prompt = build_prompt(engine.tokenizer, engine.layout, engine.codebook, n_image_tokens=engine.n_image_tokens,
                          speed=scene.speed, target=scene.targets, trajectory=scene.truth.points())
    assert prompt.ids[-1] != engine.layout.waypoint_goal  # the understanding prompt has no goal tokens
    stop = (engine.special.im_end, engine.special.endoftext)
    want = generate_commentary(default_model()[0], torch.from_numpy(preprocess(frame, engine.image_spec)), prompt,
                               stop, max_tokens=32, allow_goal=False)
    body = want[:-1] if want and want[-1] in stop else want
    np.testing.assert_array_equal(got.tokens, body)
    assert got.text == engine.tokenizer.decode(body)
    assert {"preprocess", "prompt", "encode_image", "prefill", "caption", "total"} == set(got.timings_ms)


def test_the_trained_default_names_the_family_of_held_out_trajectories(engine):
    """Most captions of 30 held-out trajectories name their family; a caption drawn by chance would name it
    for about 1 in 6 (linkvla-eval --explain measures the rate on 600, docs/model-card.md)."""
    named = 0
    for mode in ("faster", "lane_change", "stop"):
        for k in range(10):
            scene = sample_scene(HELD_OUT_SEED + 17 + k, mode)
            got = engine.explain(render(scene), speed=scene.speed, target=scene.targets, path=scene.truth.path,
                                 speed_waypoints=scene.truth.speed)
            named += family_of(got.text) == mode
    assert named >= 20, named


def test_explain_rejects_a_wrong_trajectory(engine):
    frame = render(sample_scene(1))
    with pytest.raises(InputError, match=r"expected path \(20, 2\)"):
        engine.explain(frame, speed=3.0, target=(20.0, 0.0), path=np.zeros((19, 2)), speed_waypoints=np.zeros((10, 2)))
    with pytest.raises(Exception, match="outside the action grid"):
        engine.explain(frame, speed=3.0, target=(20.0, 0.0), path=np.full((20, 2), 80.0), speed_waypoints=np.zeros((10, 2)))


def test_run_explain_reads_a_plan_line(bundles, tmp_path, capsys):
    scene = sample_scene(HELD_OUT_SEED + 3, "stop")
    img = tmp_path / "f.png"
    cv2.imwrite(str(img), render(scene))
    common = [str(bundles["int8"]), "--image", str(img), "--speed", f"{scene.speed}",
              "--target", f"{scene.targets[0, 0]},{scene.targets[0, 1]}"]
    assert run_main(common + ["--instruction", "stop the car", "--json", str(tmp_path / "plan.jsonl")]) == 0
    capsys.readouterr()
    assert run_main(common + ["--explain", str(tmp_path / "plan.jsonl"), "--json", str(tmp_path / "why.jsonl")]) == 0
    rec = json.loads(capsys.readouterr().out)
    assert isinstance(rec["explanation"], str) and "caption" in rec["timings_ms"]
    assert json.loads((tmp_path / "why.jsonl").read_text()) == rec
    (tmp_path / "bad.json").write_text('{"path": [[1, 2]]}')
    assert run_main(common + ["--explain", str(tmp_path / "bad.json")]) == 2
    assert "speed_waypoints" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        run_main([str(bundles["int8"]), "--zenoh", "--explain", str(tmp_path / "plan.jsonl")])
