"""SimLingo's published checkpoint layout: import, export, check and plan, against an oracle that is not the
toolkit's model code: transformers' InternVL vision tower and Qwen2, peft's own LoRA merge, and SimLingo's
inference (models/driving.py, llm.py greedy_sample, adaptors.py) written out in plain torch, with no KV cache."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

transformers = pytest.importorskip("transformers")

from linkvla.apps.export import main as export_main  # noqa: E402
from linkvla.core.prompt import SpecialIds  # noqa: E402
from linkvla.core.simlingo_prompt import SimLingoTemplate, build_simlingo_prompt  # noqa: E402
from linkvla.export.simlingo_checkpoint import import_simlingo  # noqa: E402
from linkvla.export.simlingo_plan import simlingo_plan  # noqa: E402
from linkvla.runtime import Engine  # noqa: E402
from linkvla.runtime.bundle import Bundle  # noqa: E402
from linkvla.runtime.preprocess import ImageSpec, preprocess  # noqa: E402
from linkvla.sim.render import render  # noqa: E402
from linkvla.sim.seeds import demo_scenes  # noqa: E402
from simlingo_layout import Sizes  # noqa: E402

MAX_ANSWER = 24  # enough answer steps to show a cached decode keeps to SimLingo's uncached one


@pytest.fixture(scope="module")
def layout(simlingo):
    """(checkpoint dir, base dir, module tree) of the session's SimLingo-layout checkpoint (tests/conftest.py)."""
    return simlingo.checkpoint, simlingo.base, simlingo.tree


@pytest.fixture(scope="module")
def bundles(simlingo):
    return simlingo.bundles


# ---- the oracle ---------------------------------------------------------------------------------------------
def _hf_vision(tree, s: Sizes, vocab: int):
    """transformers' InternVLModel holding the checkpoint's vision tower and mlp1 (InternVL names -> -hf names)."""
    vcfg = transformers.InternVLVisionConfig(
        hidden_size=s.vision, num_hidden_layers=s.vision_layers, num_attention_heads=s.vision_heads,
        intermediate_size=s.vision_mlp, image_size=s.tile, patch_size=14, attention_bias=True, layer_norm_eps=1e-6,
        use_mean_pooling=True, hidden_act="gelu")
    cfg = transformers.InternVLConfig(vision_config=vcfg.to_dict(), text_config=transformers.Qwen2Config(
        vocab_size=vocab, hidden_size=s.hidden, intermediate_size=s.intermediate, num_hidden_layers=1,
        num_attention_heads=s.heads, num_key_value_heads=s.kv_heads).to_dict(), downsample_ratio=0.5,
        vision_feature_layer=-1, vision_feature_select_strategy="default")
    hf = transformers.InternVLModel(cfg).eval()
    src = {k.removeprefix("vision_model.image_encoder.model."): v for k, v in tree.state_dict().items()
           if k.startswith("vision_model.image_encoder.model.")}
    e = "vision_model.embeddings."
    want = {"vision_tower.embeddings.cls_token": src[e + "class_embedding"],
            "vision_tower.embeddings.position_embeddings": src[e + "position_embedding"],
            "vision_tower.embeddings.patch_embeddings.projection.weight": src[e + "patch_embedding.weight"],
            "vision_tower.embeddings.patch_embeddings.projection.bias": src[e + "patch_embedding.bias"],
            "multi_modal_projector.layer_norm.weight": src["mlp1.0.weight"], "multi_modal_projector.layer_norm.bias": src["mlp1.0.bias"],
            "multi_modal_projector.linear_1.weight": src["mlp1.1.weight"], "multi_modal_projector.linear_1.bias": src["mlp1.1.bias"],
            "multi_modal_projector.linear_2.weight": src["mlp1.3.weight"], "multi_modal_projector.linear_2.bias": src["mlp1.3.bias"]}
    for i in range(s.vision_layers):
        o, h = f"vision_model.encoder.layers.{i}.", f"vision_tower.encoder.layer.{i}."
        for kind in ("weight", "bias"):
            for q, part in zip(("q_proj", "k_proj", "v_proj"), src[o + f"attn.qkv.{kind}"].chunk(3), strict=True):
                want[h + f"attention.{q}.{kind}"] = part
        pairs = {"norm1": "layernorm_before", "norm2": "layernorm_after", "attn.proj": "attention.projection_layer",
                 "mlp.fc1": "mlp.fc1", "mlp.fc2": "mlp.fc2"}
        want.update({h + f"{theirs}.{kind}": src[o + f"{ours}.{kind}"] for ours, theirs in pairs.items() for kind in ("weight", "bias")})
        want.update({h + "lambda_1": src[o + "ls1"], h + "lambda_2": src[o + "ls2"]})
    hsd = hf.state_dict()
    assert set(want) == {k for k in hsd if k.startswith(("vision_tower.", "multi_modal_projector."))}
    hf.load_state_dict({**hsd, **want})
    return hf


class Oracle:
    """SimLingo's inference from its own code, on transformers and peft."""

    def __init__(self, tree, vocab: int):
        import copy

        self.s = Sizes()
        self.vision = _hf_vision(tree, self.s, vocab)
        self.qwen = copy.deepcopy(tree.language_model.model).merge_and_unload().eval()
        self.driving, self.wp = tree.adaptors.driving, tree.wp_encoder

    @torch.no_grad()
    def plan(self, pixels: np.ndarray, prompt, eos: int, max_new: int):
        feats = self.vision.get_image_features(pixel_values=torch.from_numpy(pixels), vision_feature_layer=-1,
                                               vision_feature_select_strategy="default")
        feats = (feats.pooler_output if hasattr(feats, "pooler_output") else feats).reshape(-1, self.s.hidden)
        embed = self.qwen.model.embed_tokens
        ids = torch.from_numpy(prompt.ids)
        x = embed(ids.clamp(max=embed.num_embeddings - 1)).clone()  # LanguageAdaptor clamps the added ids
        x[torch.from_numpy(prompt.image_positions)] = feats  # replace_placeholder_tokens: image rows
        x[torch.from_numpy(prompt.target_positions)] = self.wp.mlp(torch.from_numpy(prompt.target_points))  # wp_encoder
        x, answer = x[None], []
        for _ in range(max_new):  # greedy_sample: the whole sequence again for every token, no cache
            hidden = self.qwen(inputs_embeds=x, output_hidden_states=True).hidden_states[-1][:, -1]
            token = int((hidden @ self.qwen.lm_head.weight.T).argmax())
            x = torch.cat([x, embed(torch.tensor([[token]]))], dim=1)
            answer.append(token)
            if token == eos:
                break
        q = torch.cat([self.driving.query_embeds_wps, self.driving.query_embeds_speed], dim=1)
        h = self.qwen(inputs_embeds=torch.cat([x, q], dim=1), output_hidden_states=True).hidden_states[-1][0, -30:]
        route = self.driving.route_head(h[:20]).cumsum(0)  # get_predictions: head(feature).cumsum over the points
        speed = self.driving.speed_wps_head(h[20:]).cumsum(0)
        return answer, route.numpy(), speed.numpy()


@pytest.fixture(scope="module")
def oracle(layout, bundles):
    _, base, tree = layout
    vocab = json.loads((base / "config.json").read_text())["llm_config"]["vocab_size"]
    return Oracle(tree, vocab)


def _frames(engine):
    for scene in demo_scenes(("none", "lane_change", "stop")):
        frame = render(scene)
        yield scene, frame, preprocess(frame, ImageSpec.from_bundle(engine.bundle.image))


# ---- tests ------------------------------------------------------------------------------------------------
def test_prompt_is_simlingos_template(bundles):
    """The prompt string SimLingo's datamodule makes (internlm2-chat, system prompt removed, separator <|im_end|>
    without a newline), written out by hand, tokenized whole as SimLingo does."""
    tok = Bundle.open(bundles["float32"]).tokenizer()
    got = build_simlingo_prompt(tok, SimLingoTemplate(), n_image_tokens=3, speed=5.24, target=[[8.0, 0.5], [16.0, 1.0]])
    text = ("<|im_start|>user\n<img>" + "<IMG_CONTEXT>" * 3 + "</img>\nCurrent speed: 5.2 m/s. Target waypoint: "
            "<TARGET_POINT><TARGET_POINT>. Predict the waypoints.<|im_end|><|im_start|>assistant\n")
    assert got.ids.tolist() == tok.encode(text, add_special_tokens=False).ids
    head = len(tok.encode("<|im_start|>user\n<img>", add_special_tokens=False).ids)
    assert got.image_positions.tolist() == [head, head + 1, head + 2]
    assert [tok.id_to_token(int(i)) for i in got.ids[got.target_positions]] == ["<TARGET_POINT>"] * 2
    cot = build_simlingo_prompt(tok, SimLingoTemplate(), n_image_tokens=3, speed=5.24, target=[[8, 0.5], [16, 1]], cot=True)
    assert tok.decode(cot.ids.tolist(), skip_special_tokens=False).endswith("What should the ego do next?<|im_end|><|im_start|>assistant\n")


def test_lora_is_merged_with_the_checkpoints_own_scale(layout):
    ckpt, base, tree = layout
    imported = import_simlingo(ckpt, base)
    import copy

    want = copy.deepcopy(tree.language_model.model).merge_and_unload().state_dict()
    ours = imported.model.state_dict()
    for i in range(Sizes().layers):
        for our, theirs in (("attn.wq", "self_attn.q_proj"), ("attn.wo", "self_attn.o_proj"), ("mlp.down", "mlp.down_proj")):
            torch.testing.assert_close(ours[f"decoder.layers.{i}.{our}.weight"], want[f"model.layers.{i}.{theirs}.weight"])
    assert imported.source["lora"] == {"lora": True, "r": 4, "lora_alpha": 12, "scale": 3.0, "pairs": 7 * Sizes().layers}


def test_cached_answer_and_waypoints_are_simlingos_uncached_inference(layout, oracle):
    """The reference plan keeps a KV cache; SimLingo re-runs the whole sequence for each token. Same tokens."""
    ckpt, base, _ = layout
    imported = import_simlingo(ckpt, base)
    tok = imported.tokenizer
    eos = tok.token_to_id("<|im_end|>")
    n_img = imported.model.cfg.tiles_per_frame * imported.model.cfg.tokens_per_tile
    spec = ImageSpec(tiles=2, tile_size=Sizes().tile, mean=(0.485, 0.456, 0.406), std=(0.229, 0.224, 0.225))
    from linkvla.core.text_tokenizer import text_tokenizer

    for scene in demo_scenes(("none", "stop")):
        pixels = preprocess(render(scene), spec)
        prompt = build_simlingo_prompt(text_tokenizer(tok), SimLingoTemplate(), n_image_tokens=n_img, speed=scene.speed,
                                       target=scene.targets)
        got = simlingo_plan(imported.model, torch.from_numpy(pixels), prompt, eos, MAX_ANSWER)
        answer, route, speed = oracle.plan(pixels, prompt, eos, MAX_ANSWER)
        assert got.answer == answer
        np.testing.assert_allclose(got.path, route, atol=1e-4)
        np.testing.assert_allclose(got.speed, speed, atol=1e-4)


def test_bundles_check_and_plan_as_the_oracle(bundles, oracle):
    for recipe, bundle in bundles.items():
        assert export_main(["--check", str(bundle)]) == 0, recipe
    engine = Engine.load(bundles["float32"])
    eos = SpecialIds.from_tokenizer(engine.tokenizer).im_end
    for scene, frame, pixels in _frames(engine):
        plan = engine.plan(frame, speed=scene.speed, target=scene.targets)
        prompt = build_simlingo_prompt(engine.tokenizer, engine.template, n_image_tokens=engine.n_image_tokens,
                                       speed=scene.speed, target=scene.targets)
        answer, route, speed = oracle.plan(pixels, prompt, eos, engine.max_answer)
        assert plan.plan == "mlp" and plan.path.shape == (20, 2) and plan.speed.shape == (10, 2)
        assert engine.tokenizer.decode([t for t in answer if t != eos]) == plan.extra["answer"]
        np.testing.assert_allclose(plan.path, route, atol=1e-3)
        np.testing.assert_allclose(plan.speed, speed, atol=1e-3)
    for recipe in ("int8", "int4"):
        quantized = json.loads((bundles[recipe] / "bundle.json").read_text())["quantization"]
        assert quantized["golden_deviation_m"]["after_golden_answer"]["mean"] <= quantized["bounds"]["mean_m"]
        assert quantized["graphs"]["language"]["quantized_ops"], recipe  # the decoder is quantized, not left float


def test_linkvla_run_plans_with_no_torch_importable(bundles, tmp_path):
    import cv2

    frame = tmp_path / "frame.png"
    cv2.imwrite(str(frame), render(next(iter(demo_scenes(("none",))))))
    out = tmp_path / "plans.jsonl"
    code = ("import sys; sys.modules['torch'] = None; from linkvla.apps.run import main; "
            f"sys.exit(main([{str(bundles['int8'])!r}, '--image', {str(frame)!r}, '--speed', '4.0', '--target', "
            f"'10,0.5;20,1.0', '--cot', '--json', {str(out)!r}]))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    row = json.loads(out.read_text().splitlines()[0])
    assert row["plan"] == "mlp" and np.shape(row["path"]) == (20, 2) and np.shape(row["speed_waypoints"]) == (10, 2)
    assert isinstance(row["commentary"], str) and {"prefill", "answer", "drive"} <= set(row["timings_ms"])


# ---- what the exporter refuses, each with exit 2 and the problem named -------------------------------------
def _export(args, capsys):
    code = export_main(args)
    return code, capsys.readouterr().err


def test_a_missing_or_wrong_base_is_named(layout, tmp_path, capsys):
    ckpt, base, _ = layout
    code, err = _export([str(ckpt), "-o", str(tmp_path / "b")], capsys)
    assert code == 2 and "--base INTERNVL2_DIR" in err
    wrong = tmp_path / "wrong-base"
    wrong.mkdir()
    config = json.loads((base / "config.json").read_text())
    config["llm_config"]["intermediate_size"] = 96
    (wrong / "config.json").write_text(json.dumps(config))
    (wrong / "tokenizer.json").write_bytes((base / "tokenizer.json").read_bytes())
    code, err = _export([str(ckpt), "--base", str(wrong), "-o", str(tmp_path / "b")], capsys)
    assert code == 2 and "different" in err and "mlp.gate_proj" in err and "trained from" in err


def test_a_truncated_checkpoint_is_named(layout, tmp_path, capsys):
    ckpt, base, _ = layout
    copy = tmp_path / "simlingo"
    (copy / ".hydra").mkdir(parents=True)
    (copy / ".hydra" / "config.yaml").write_bytes((ckpt / ".hydra" / "config.yaml").read_bytes())
    pt = next(ckpt.glob("checkpoints/*/pytorch_model.pt"))
    cut = copy / pt.relative_to(ckpt)
    cut.parent.mkdir(parents=True)
    cut.write_bytes(pt.read_bytes()[: pt.stat().st_size // 2])
    code, err = _export([str(copy), "--base", str(base), "-o", str(tmp_path / "b")], capsys)
    assert code == 2 and "cannot be read as a PyTorch state dict" in err


@pytest.mark.parametrize("change", ["missing", "extra"])
def test_a_missing_or_extra_key_is_named(layout, tmp_path, capsys, change):
    ckpt, base, _ = layout
    pt = next(ckpt.glob("checkpoints/*/pytorch_model.pt"))
    state = torch.load(pt)
    if change == "missing":
        del state["adaptors.driving.query_embeds_speed"]
        key = "adaptors.driving.query_embeds_speed"
    else:
        key = "adaptors.driving.extra_head.weight"
        state[key] = torch.zeros(2, 2)
    copy = tmp_path / "simlingo"
    (copy / ".hydra").mkdir(parents=True)
    (copy / ".hydra" / "config.yaml").write_bytes((ckpt / ".hydra" / "config.yaml").read_bytes())
    out = copy / pt.relative_to(ckpt)
    out.parent.mkdir(parents=True)
    torch.save(state, out)
    code, err = _export([str(copy), "--base", str(base), "-o", str(tmp_path / "b")], capsys)
    assert code == 2 and change.replace("extra", "unexpected") in err and key in err


def test_the_engine_refuses_what_simlingos_prompt_cannot_say(bundles):
    from linkvla.core.prompt import PromptError
    from linkvla.runtime.preprocess import InputError

    engine = Engine.load(bundles["int8"])
    scene, frame, _ = next(_frames(engine))
    for kw, message in ((dict(target=scene.targets, instruction="go faster"), "not a command or an instruction"),
                        (dict(target=[[10.0, 0.0]]), r"two route targets as finite \(2, 2\)"),
                        (dict(target=None, command="turn left"), "not a command"),
                        (dict(target=None), "needs its two route targets")):
        with pytest.raises(PromptError, match=message):
            engine.plan(frame, speed=scene.speed, **kw)
        with pytest.raises(PromptError, match=message):
            engine.check_inputs(speed=scene.speed, **kw)
    with pytest.raises(InputError, match="plan 'ar' decodes action tokens"):
        engine.plan(frame, speed=scene.speed, target=scene.targets, plan="ar")
    with pytest.raises(InputError, match="cannot read a trajectory back"):
        engine.explain(frame, speed=scene.speed, target=scene.targets, path=np.zeros((20, 2)), speed_waypoints=np.zeros((10, 2)))


def test_a_prompt_prefilled_in_chunks_gives_the_one_calls_logits_and_plan(bundles):
    """Chunks of 16 tokens split the tiny prompt's image rows and target points between calls."""
    from linkvla.runtime.mlp_phases import MlpPhases

    bundle = Bundle.open(bundles["float32"])
    one, chunked = MlpPhases(bundle, prefill_chunk=None), MlpPhases(bundle, prefill_chunk=16)
    engine = Engine.load(bundles["float32"])
    eos = SpecialIds.from_tokenizer(engine.tokenizer).im_end
    scene, _, pixels = next(_frames(engine))
    prompt = build_simlingo_prompt(engine.tokenizer, engine.template, n_image_tokens=engine.n_image_tokens,
                                   speed=scene.speed, target=scene.targets)
    assert len(prompt.ids) > 32 and prompt.target_positions.min() >= 16  # at least three chunks, targets past the first
    image = one.encode_image(pixels)
    (a, _), (b, _) = one.prefill(prompt, image), chunked.prefill(prompt, image)
    np.testing.assert_allclose(a, b, atol=1e-5)
    (ans_a, path_a, speed_a), (ans_b, path_b, speed_b) = (p.plan(pixels, prompt, eos, 8) for p in (one, chunked))
    assert ans_a == ans_b
    np.testing.assert_allclose(path_a, path_b, atol=1e-4)
    np.testing.assert_allclose(speed_a, speed_b, atol=1e-4)
