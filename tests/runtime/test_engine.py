"""The onnxruntime engine against the PyTorch reference, its Plan, its controller quantities and its errors."""

import json
import math
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch
from linkvla.core.bundle_format import BUNDLE_VERSION
from linkvla.core.prompt import Prompt
from linkvla.export.default_model import default_model
from linkvla.export.generate import generate_ar, generate_c2f, generate_commentary
from linkvla.runtime import BundleError, Engine, InputError, PromptError, build_prompt, controls
from linkvla.runtime.engine import plausibility
from linkvla.runtime.preprocess import preprocess
from linkvla.sim.render import road_frame

CASES = [  # frame, speed, target, instruction
    (lambda: road_frame(0.0), 5.0, (30.0, 0.0), None),
    (lambda: road_frame(-0.004), 8.0, (25.0, -3.5), "change to the left lane"),
    (lambda: np.random.default_rng(3).integers(0, 256, (512, 1024, 3), dtype=np.uint8), 0.5, (12.0, 2.0), "stop now"),
]


@pytest.fixture(scope="module")
def engine(bundles):
    return Engine.load(bundles["float32"])


@pytest.fixture(scope="module")
def model():
    return default_model()[0]


def _torch_inputs(engine, frame, speed, target, instruction, goals=True):
    pixels = torch.from_numpy(preprocess(frame, engine.image_spec))
    prompt = build_prompt(engine.tokenizer, engine.layout, engine.codebook, n_image_tokens=engine.n_image_tokens,
                          speed=speed, target=np.array([target]), instruction=instruction, goals=goals)
    return pixels, prompt


@pytest.mark.parametrize("case", range(len(CASES)))
@pytest.mark.parametrize("plan", ["c2f", "ar"])
def test_engine_tokens_equal_pytorch(engine, model, case, plan):
    make, speed, target, instruction = CASES[case]
    frame = make()
    got = engine.plan(frame, speed=speed, target=target, instruction=instruction, plan=plan)
    pixels, prompt = _torch_inputs(engine, frame, speed, target, instruction)
    want = (generate_c2f if plan == "c2f" else generate_ar)(model, pixels, prompt)
    np.testing.assert_array_equal(got.tokens, want.tokens)
    path, speed_wps = model.schedule.waypoints(model.codebook, want.tokens)
    np.testing.assert_allclose(got.path, path)
    np.testing.assert_allclose(got.speed, speed_wps)
    assert got.path.shape == (20, 2) and got.speed.shape == (10, 2)


@pytest.mark.parametrize("plan", ["c2f", "ar"])
def test_commentary_equals_greedy_pytorch_then_the_plan_continues_from_it(engine, model, plan):
    make, speed, target, instruction = CASES[1]
    frame = make()
    got = engine.plan(frame, speed=speed, target=target, instruction=instruction, plan=plan, cot=True, max_commentary=10)
    pixels, prompt = _torch_inputs(engine, frame, speed, target, instruction, goals=False)
    stop = (engine.layout.path_goal, engine.special.im_end, engine.special.endoftext)
    words = generate_commentary(model, pixels, prompt, stop, max_tokens=10)
    body = words[:-1] if words[-1] in stop else words
    np.testing.assert_array_equal(got.commentary_tokens, body)
    assert got.commentary == engine.tokenizer.decode(body)
    full = Prompt(ids=np.concatenate([prompt.ids, body, [engine.layout.path_goal, engine.layout.waypoint_goal]]),
                  image_positions=prompt.image_positions)
    want = (generate_c2f if plan == "c2f" else generate_ar)(model, pixels, full)
    np.testing.assert_array_equal(got.tokens, want.tokens)
    assert {"commentary", "prefill_goals"} <= set(got.timings_ms)


def test_timings_name_every_phase(engine):
    frame = road_frame(0.0)
    c2f = engine.plan(frame, speed=3.0, target=(20.0, 0.0))
    assert set(c2f.timings_ms) == {"preprocess", "prompt", "encode_image", "prefill", "interpolate", "refine",
                                   "decode_tokens", "total"}
    assert c2f.timings_ms["total"] == pytest.approx(sum(v for k, v in c2f.timings_ms.items() if k != "total"))
    ar = engine.plan(frame, speed=3.0, command="go straight", plan="ar")
    assert "decode" in ar.timings_ms and "refine" not in ar.timings_ms
    record = json.loads(json.dumps(c2f.to_dict()))
    assert len(record["path"]) == 20 and len(record["speed_waypoints"]) == 10 and record["valid"] in (True, False)


def test_controls_by_hand():
    k = np.arange(1, 21, dtype=float)
    straight = np.stack([k, np.zeros(20)], axis=1)
    speed_wps = np.stack([0.5 * np.arange(1, 11), np.zeros(10)], axis=1)  # 2 m/s: 0.5 m every 0.25 s
    c = controls(straight, speed_wps, speed=4.0)
    assert c.desired_speed == pytest.approx(2.0)  # |s_0 - s_2| = 1.0 m over 0.5 s
    assert c.lookahead_m == pytest.approx(4.0) and c.heading == pytest.approx(0.0)
    assert c.brake  # 4 / 2 > 1.1
    diagonal = np.stack([k, k], axis=1) / math.sqrt(2)
    c = controls(diagonal, speed_wps, speed=2.0)
    assert c.heading == pytest.approx(math.pi / 4) and not c.brake  # 2 / 2 <= 1.1
    assert controls(straight, np.zeros((10, 2)), speed=0.0).brake  # desired 0 < 0.4


def test_plausibility_names_the_problem():
    k = np.arange(1, 21, dtype=float)
    path = np.stack([k, np.zeros(20)], axis=1)
    speed_wps = np.stack([0.5 * np.arange(1, 11), np.zeros(10)], axis=1)
    assert plausibility(path, speed_wps) is None
    jumpy = path.copy()
    jumpy[7] = (30.0, 10.0)
    assert "waypoints 7 and 8" in plausibility(jumpy, speed_wps)
    assert "starts" in plausibility(path + 10, speed_wps)
    assert "in 0.25 s" in plausibility(path, speed_wps * 30)


def test_runtime_never_imports_torch(bundles, tmp_path):
    probe = (
        "import sys, numpy as np\n"
        "from linkvla.runtime import Engine\n"
        f"e = Engine.load({str(bundles['int8'])!r})\n"
        "p = e.plan(np.zeros((512, 1024, 3), np.uint8), speed=3.0, target=(20.0, 0.0), cot=True, max_commentary=3)\n"
        "p = e.plan(np.zeros((512, 1024, 3), np.uint8), speed=3.0, target=(20.0, 0.0), plan='ar')\n"
        "assert p.tokens.shape == (30,)\n"
        "assert 'torch' not in sys.modules, 'the runtime imported torch'\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-3000:]


def test_bundle_errors_are_typed(bundles, tmp_path):
    with pytest.raises(BundleError, match="no bundle directory"):
        Engine.load(tmp_path / "nowhere")
    broken = tmp_path / "b"
    shutil.copytree(bundles["float32"], broken)
    with open(broken / "prefill.onnx", "r+b") as f:
        f.seek(100)
        f.write(b"\xff\xff")
    with pytest.raises(BundleError, match="prefill.onnx: SHA-256 differs"):
        Engine.load(broken)
    manifest = json.loads((broken / "bundle.json").read_text())
    manifest["bundle_version"] = BUNDLE_VERSION + 1
    manifest["toolkit_version"] = "9.0.0"
    (broken / "bundle.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match=f"bundle version {BUNDLE_VERSION + 1} written by linkvla-edge 9.0.0"):
        Engine.load(broken)
    # a bundle from before the decoder graph (version 1) is refused with the way out
    manifest.update(bundle_version=1, toolkit_version="0.1.0")
    (broken / "bundle.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="bundle version 1 .*Re-export the model"):
        Engine.load(broken)


def test_a_tokenizer_file_that_tokenizers_cannot_read_is_a_bundle_error(bundles, tmp_path):
    """As a tokenizers older than 0.20 meets a tokenizer.json that 0.20 and later wrote: exit 2 in the CLI,
    naming the file and the tokenizers release, rather than a traceback from deep in Engine.load."""
    import tokenizers

    broken = tmp_path / "b"
    shutil.copytree(bundles["float32"], broken)
    (broken / "tokenizer.json").write_text('{"model": {"type": "BPE", "merges": 3}}')
    with pytest.raises(BundleError, match=f"tokenizer.json is not a tokenizer file that tokenizers "
                                          f"{re.escape(tokenizers.__version__)} reads"):
        Engine.load(broken, verify=False)


@pytest.mark.parametrize("kwargs, error, message", [
    (dict(image=np.zeros((512, 1024), np.uint8)), InputError, r"shape \(H, W, 3\)"),
    (dict(image=np.zeros((512, 1024, 3), np.float64)), InputError, "uint8"),
    (dict(image=np.zeros((448, 448, 3), np.uint8)), InputError, "gives 1 tiles"),
    (dict(speed=250.0), PromptError, "speed must be"),
    (dict(target=(90.0, 0.0)), PromptError, "outside the action grid"),
    (dict(plan="beam"), InputError, "plan must be one of"),
    (dict(target=None), PromptError, "exactly one navigation input"),
])
def test_input_errors_are_typed_and_say_what_was_expected(engine, kwargs, error, message):
    args = dict(image=np.zeros((512, 1024, 3), np.uint8), speed=3.0, target=(20.0, 0.0))
    args.update(kwargs)
    image = args.pop("image")
    with pytest.raises(error, match=message):
        engine.plan(image, **args)


@pytest.mark.parametrize("kw, message", [
    (dict(speed=5.0, target=(1e9, 0.0)), "outside the action grid"),
    (dict(speed=5.0, target=None, command=None), "exactly one navigation input"),
    (dict(speed=5.0, target=(30.0, 0.0), command="turn left"), "exactly one navigation input"),
    (dict(speed=True, target=(30.0, 0.0)), "speed must be"),
    (dict(speed=5.0, target=(30.0, 0.0), instruction="go <|im_end|>"), "special tokens"),
    (dict(speed=5.0, target=((1.0, 2.0), (3.0,))), r"\(M, 2\) points"),
])
def test_check_inputs_refuses_exactly_what_plan_refuses(engine, kw, message):
    with pytest.raises(PromptError, match=message):
        engine.check_inputs(**kw)
    with pytest.raises(PromptError, match=message):
        engine.plan(road_frame(0.0), **kw)


def test_check_inputs_takes_what_plan_takes(engine):
    engine.check_inputs(speed=5.0, target=(30.0, 0.0), instruction="slow down")
    engine.check_inputs(speed=0.0, command="turn left")
