"""The published InternVL2-1B layout (Qwen2's slow-tokenizer files, no tokenizer.json, bf16, original key
names) at tiny dimensions: it exports with --quantize, its tokenizer is the published one, and a directory
that lacks something is refused before any graph is exported."""

import json
import shutil

import numpy as np
import pytest
from linkvla.apps.export import main as export_main
from linkvla.core.prompt import build_prompt, load_tokenizer
from linkvla.core.shipped import TINY_TOKENIZER
from linkvla.export import LinkVLA, init_weights
from linkvla.export.check import UNTRAINED_ACTION_BOUNDS
from linkvla.export.checkpoint import import_internvl, inspect_checkpoint
from linkvla.export.qwen2_tokenizer import tokenizer_from_slow_files
from linkvla.runtime import Engine
from published_layout import TOKENIZER_FILES, layout_config, write_published_layout


@pytest.fixture(scope="module")
def published(tmp_path_factory, qwen2_vocab):
    model = init_weights(LinkVLA(layout_config("tiny")), seed=5).eval()  # std 0.02, the scale of trained weights
    return write_published_layout(tmp_path_factory.mktemp("published") / "InternVL2-1B", model, vocabulary=qwen2_vocab)


@pytest.fixture(scope="module")
def exported(published, tmp_path_factory):
    out = tmp_path_factory.mktemp("published-bundle") / "int8"
    code = export_main([str(published), "--quantize", "-o", str(out)])
    return code, out


def test_the_layout_is_the_downloads(published):
    names = {f.name for f in published.iterdir()}
    assert "tokenizer.json" not in names and set(TOKENIZER_FILES) | {"config.json", "model.safetensors"} <= names
    assert inspect_checkpoint(published).tokenizer == "vocab.json + merges.txt"


def test_quantized_export_of_the_published_layout(exported, published, capsys):
    code, out = exported
    assert code == 0
    manifest = json.loads((out / "bundle.json").read_text())
    source, q = manifest["source"], manifest["quantization"]
    assert source["tokenizer"] == "vocab.json + merges.txt" and source["action_rows"] == "drawn at import, seed 0"
    assert q["bounds"] == UNTRAINED_ACTION_BOUNDS["int8"] and q["golden_min_logit_r"] >= q["bounds"]["min_logit_r"]
    # the bundle's tokenizer.json is the published tokenizer: same ids on a real prompt
    slow, bundled = tokenizer_from_slow_files(published), load_tokenizer(out / "tokenizer.json")
    text = "<|im_start|>user\n<img><IMG_CONTEXT></img>\nCurrent speed: 6.0 m/s. Instruction: 前方左转 🚗.<|im_end|>\n"
    assert bundled.encode(text).ids == slow.encode(text).ids and bundled.get_vocab_size() == 151_655
    assert export_main(["--check", str(out)]) == 0
    report = capsys.readouterr().out
    assert "bounds for untrained action rows (drawn at import, seed 0)" in report
    assert "PyTorch re-run of internvl model reproduces the golden outputs" in report


def test_the_exported_bundle_plans_a_frame_with_real_prompt_lengths(exported):
    code, out = exported
    engine = Engine.load(out, threads=1)
    image = np.full((512, 1024, 3), 90, np.uint8)
    plan = engine.plan(image, speed=6.0, target=np.array([[30.0, -2.0]]), instruction="go faster")
    assert plan.tokens.shape == (30,)
    prompt = build_prompt(engine.tokenizer, engine.layout, engine.codebook, n_image_tokens=engine.n_image_tokens,
                          speed=6.0, target=np.array([[30.0, -2.0]]), instruction="go faster", template=engine.template)
    # Qwen2 words are single tokens ("Current", " speed"); the tiny tokenizer spells them in pieces
    tiny = build_prompt(load_tokenizer(TINY_TOKENIZER), engine.layout.__class__(text_vocab=512, n_action=engine.layout.n_action),
                        engine.codebook, n_image_tokens=engine.n_image_tokens, speed=6.0, target=np.array([[30.0, -2.0]]),
                        instruction="go faster", template=engine.template)
    assert len(prompt.ids) < len(tiny.ids)


def test_a_tokenizer_json_beside_the_slow_files_is_used(published, tmp_path):
    ckpt = shutil.copytree(published, tmp_path / "fast")
    shutil.copyfile(TINY_TOKENIZER, ckpt / "tokenizer.json")  # 512 tokens: tells it apart from the slow files' 151,655
    imported = import_internvl(ckpt)
    assert imported.source["tokenizer"] == "tokenizer.json"
    assert imported.tokenizer.get_vocab_size(with_added_tokens=True) == 512


@pytest.mark.parametrize("remove, listed", [
    (("vocab.json",), "missing tokenizer.json or vocab.json + merges.txt"),
    (("merges.txt",), "missing tokenizer.json or vocab.json + merges.txt"),
    (("model.safetensors",), r"missing \*.safetensors"),
    (("config.json",), "missing config.json"),
])
def test_a_directory_lacking_files_is_refused_before_any_graph(published, tmp_path, capsys, remove, listed):
    ckpt = shutil.copytree(published, tmp_path / "ckpt")
    for name in remove:
        (ckpt / name).unlink()
    assert export_main([str(ckpt), "--quantize", "-o", str(tmp_path / "out")]) == 1
    captured = capsys.readouterr()
    assert listed.replace("\\", "") in captured.err and "It looked for an InternVL2 directory as published" in captured.err
    assert "export" not in captured.out and not (tmp_path / "out").exists()


def test_tokenizer_files_of_another_model_are_refused_before_any_graph(published, tmp_path, capsys):
    ckpt = shutil.copytree(published, tmp_path / "ckpt")
    config = json.loads((ckpt / "config.json").read_text())
    config["llm_config"]["vocab_size"] = 151_000  # a checkpoint whose embedding is smaller than its tokenizer
    (ckpt / "config.json").write_text(json.dumps(config))
    assert export_main([str(ckpt), "-o", str(tmp_path / "out")]) == 1
    assert "the tokenizer (vocab.json + merges.txt) has 151655 tokens but config.json's vocab_size is 151000" in capsys.readouterr().err
    config["llm_config"]["vocab_size"] = 151_655
    (ckpt / "config.json").write_text(json.dumps(config))
    (ckpt / "added_tokens.json").unlink()  # slow files without their added tokens: no chat-template tokens
    (ckpt / "tokenizer_config.json").write_text("{}")
    assert export_main([str(ckpt), "-o", str(tmp_path / "out")]) == 1
    assert "lacks the chat-template special tokens" in capsys.readouterr().err


def test_an_unreadable_tokenizer_json_is_named(published, tmp_path, capsys):
    ckpt = shutil.copytree(published, tmp_path / "ckpt")
    (ckpt / "tokenizer.json").write_text('{"version": "1.0", "model": ')
    assert export_main([str(ckpt), "-o", str(tmp_path / "out")]) == 1
    assert "tokenizer.json is not a `tokenizers` file" in capsys.readouterr().err
