"""Importing InternVL2-format directories, LoRA merging, and the toolkit's own checkpoint format."""

import copy
import json

import pytest
import torch
from linkvla.core.shipped import TINY_TOKENIZER
from linkvla.export import LinkVLA, init_weights, preset
from linkvla.export.checkpoint import (
    CheckpointError,
    import_internvl,
    load_checkpoint,
    save_checkpoint,
    to_internvl_state,
)
from published_layout import published_config, write_internvl_dir


@pytest.fixture()
def source():
    return init_weights(LinkVLA(preset("tiny")), seed=11, std=0.2).eval()


@pytest.mark.parametrize("shards", [1, 3])
def test_import_keeps_every_base_weight_and_extends_the_vocabulary(tmp_path, source, shards):
    state = to_internvl_state(source, dtype=torch.bfloat16)
    model = import_internvl(write_internvl_dir(tmp_path / "ckpt", state, shards), name="tiny").model
    assert model.cfg == source.cfg
    sd, ref = model.state_dict(), source.state_dict()
    text = source.cfg.language.text_vocab
    for key in set(ref) - {"head_action.weight"}:
        want = ref[key][:text] if key == "embed.weight" else ref[key]
        got = sd[key][:text] if key == "embed.weight" else sd[key]
        torch.testing.assert_close(got, want.to(torch.bfloat16).float(), atol=0, rtol=0)
    # the new rows follow the statistics of the text rows and are the same on every import
    new = sd["embed.weight"][text:]
    assert new.shape[0] == model.layout.n_action + 2
    torch.testing.assert_close(new.mean(0), sd["embed.weight"][:text].mean(0), atol=0.02, rtol=0)
    assert sd["head_action.weight"].shape == (model.layout.n_action + 2, model.cfg.language.hidden)
    again = import_internvl(tmp_path / "ckpt", name="tiny").model
    assert torch.equal(again.state_dict()["head_action.weight"], sd["head_action.weight"])
    assert torch.equal(again.state_dict()["embed.weight"], sd["embed.weight"])
    assert not torch.equal(sd["embed.weight"][text:], sd["head_action.weight"])


@torch.no_grad()
def test_import_of_an_extended_linkvla_checkpoint_keeps_its_action_rows(tmp_path, source):
    state = to_internvl_state(source, dtype=torch.float32, text_only_vocab=False)
    assert state["language_model.lm_head.weight"].shape[0] == source.layout.vocab_size
    model = import_internvl(write_internvl_dir(tmp_path / "ext", state), name="tiny").model
    for key, value in source.state_dict().items():
        assert torch.equal(model.state_dict()[key], value), key
    ids = torch.arange(0, 50)[None] * 113 % source.layout.vocab_size
    assert torch.equal(model(ids), source(ids))


def test_import_of_a_lora_checkpoint_equals_import_of_the_merged_one(tmp_path, source):
    state = to_internvl_state(source, dtype=torch.float32)
    key = "language_model.model.layers.1.mlp.down_proj.weight"
    a = torch.randn(4, state[key].shape[1], generator=torch.Generator().manual_seed(0))
    b = torch.randn(state[key].shape[0], 4, generator=torch.Generator().manual_seed(1))
    lora = {k.replace("language_model.", "language_model.base_model.model."): v for k, v in state.items() if k.startswith("language_model.")}
    lora.update({k: v for k, v in state.items() if not k.startswith("language_model.")})
    base = "language_model.base_model.model.model.layers.1.mlp.down_proj"
    lora[f"{base}.base_layer.weight"] = lora.pop(f"{base}.weight")
    lora[f"{base}.lora_A.weight"], lora[f"{base}.lora_B.weight"] = a, b
    merged = dict(state)
    merged[key] = state[key] + 2.0 * b @ a
    m1 = import_internvl(write_internvl_dir(tmp_path / "lora", lora), name="tiny").model
    m2 = import_internvl(write_internvl_dir(tmp_path / "merged", merged), name="tiny").model
    for k, v in m2.state_dict().items():
        torch.testing.assert_close(m1.state_dict()[k], v)


def test_missing_unexpected_and_misshaped_keys_are_listed_in_one_error(tmp_path, source):
    state = to_internvl_state(source, dtype=torch.float32)
    del state["language_model.model.layers.0.mlp.up_proj.weight"]
    state["vision_model.encoder.layers.0.attn.q_norm.weight"] = torch.ones(3)
    state["mlp1.1.bias"] = torch.zeros(5)
    with pytest.raises(CheckpointError) as err:
        import_internvl(write_internvl_dir(tmp_path / "bad", state), name="tiny")
    msg = str(err.value)
    assert "missing (1): language_model.model.layers.0.mlp.up_proj.weight" in msg
    assert "unexpected (1): vision_model.encoder.layers.0.attn.q_norm.weight" in msg
    assert "wrong shape (1): mlp1.1.bias: (5,), expected (64,)" in msg


def test_directory_lacking_files_lists_what_was_looked_for(tmp_path, source):
    with pytest.raises(CheckpointError) as err:
        import_internvl(tmp_path)
    assert "missing config.json; *.safetensors; tokenizer.json or vocab.json + merges.txt (found: nothing)" in str(err.value)
    assert "a toolkit checkpoint: linkvla.json, model.safetensors, tokenizer.json" in str(err.value)
    (tmp_path / "config.json").write_text(json.dumps(published_config(preset("tiny"))))
    (tmp_path / "vocab.json").write_text("{}")
    with pytest.raises(CheckpointError, match=r"missing \*.safetensors; tokenizer.json or vocab.json \+ merges.txt "
                                              r"\(found: config.json, vocab.json\)"):
        import_internvl(tmp_path)
    write_internvl_dir(tmp_path, to_internvl_state(source))
    (tmp_path / "config.json").write_text(json.dumps({"llm_config": {}}))
    with pytest.raises(ValueError, match="missing key"):
        import_internvl(tmp_path)
    with pytest.raises(CheckpointError, match="not a directory"):
        import_internvl(tmp_path / "config.json")


@torch.no_grad()
def test_toolkit_checkpoint_round_trip(tmp_path, source):
    path = save_checkpoint(source, tmp_path / "tk", TINY_TOKENIZER)
    loaded = load_checkpoint(path)
    ids = torch.arange(0, 40)[None] * 7 % source.layout.vocab_size
    assert torch.equal(loaded(ids), source(ids))
    assert (path / "tokenizer.json").read_bytes() == TINY_TOKENIZER.read_bytes()
    meta = json.loads((path / "linkvla.json").read_text())
    assert meta["layout"]["path_goal"] == source.layout.path_goal


def test_toolkit_checkpoint_errors(tmp_path, source):
    path = save_checkpoint(source, tmp_path / "tk", TINY_TOKENIZER)
    with pytest.raises(CheckpointError, match="import_internvl"):
        load_checkpoint(tmp_path)
    meta = json.loads((path / "linkvla.json").read_text())
    bad = copy.deepcopy(meta)
    bad["version"] = 99
    (path / "linkvla.json").write_text(json.dumps(bad))
    with pytest.raises(CheckpointError, match="version 99"):
        load_checkpoint(path)
    meta["config"]["language"]["layers"] = 3
    (path / "linkvla.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="decoder.layers.2"):
        load_checkpoint(path)
