"""Importing InternVL2-format directories, LoRA merging, and the toolkit's own checkpoint format."""

import copy
import json
import shutil
from pathlib import Path

import pytest
import torch
from linkvla.core.embedded import TINY_TOKENIZER
from linkvla.export import LinkVLA, init_weights, preset
from linkvla.export.checkpoint import (
    CheckpointError,
    import_internvl,
    load_checkpoint,
    merge_lora,
    save_checkpoint,
    to_internvl_state,
)
from safetensors.torch import save_file

DATA = Path(__file__).resolve().parents[1] / "data"


def _tiny_internvl_config() -> dict:
    """The published InternVL2-1B config.json with the tiny preset's numbers put in."""
    d = json.loads((DATA / "internvl2-1b-config.json").read_text())
    cfg = preset("tiny")
    d["force_image_size"] = cfg.vision.image_size
    d["vision_config"].update(image_size=cfg.vision.image_size, hidden_size=cfg.vision.hidden,
                              num_hidden_layers=cfg.vision.layers, num_attention_heads=cfg.vision.heads,
                              intermediate_size=cfg.vision.mlp)
    d["llm_config"].update(hidden_size=cfg.language.hidden, num_hidden_layers=cfg.language.layers,
                           num_attention_heads=cfg.language.heads, num_key_value_heads=cfg.language.kv_heads,
                           intermediate_size=cfg.language.intermediate, vocab_size=cfg.language.text_vocab)
    return d


@pytest.fixture()
def source():
    return init_weights(LinkVLA(preset("tiny")), seed=11, std=0.2).eval()


def _write_internvl_dir(path: Path, state: dict, shards: int = 1) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    (path / "config.json").write_text(json.dumps(_tiny_internvl_config()))
    keys = sorted(state)
    for s in range(shards):
        save_file({k: state[k] for k in keys[s::shards]}, str(path / f"model-{s + 1:05d}-of-{shards:05d}.safetensors"))
    shutil.copyfile(TINY_TOKENIZER, path / "tokenizer.json")
    return path


@pytest.mark.parametrize("shards", [1, 3])
def test_import_keeps_every_base_weight_and_extends_the_vocabulary(tmp_path, source, shards):
    state = to_internvl_state(source, dtype=torch.bfloat16)
    model = import_internvl(_write_internvl_dir(tmp_path / "ckpt", state, shards), name="tiny")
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
    again = import_internvl(tmp_path / "ckpt", name="tiny")
    assert torch.equal(again.state_dict()["head_action.weight"], sd["head_action.weight"])
    assert torch.equal(again.state_dict()["embed.weight"], sd["embed.weight"])
    assert not torch.equal(sd["embed.weight"][text:], sd["head_action.weight"])


@torch.no_grad()
def test_import_of_an_extended_linkvla_checkpoint_keeps_its_action_rows(tmp_path, source):
    state = to_internvl_state(source, dtype=torch.float32, text_only_vocab=False)
    assert state["language_model.lm_head.weight"].shape[0] == source.layout.vocab_size
    model = import_internvl(_write_internvl_dir(tmp_path / "ext", state), name="tiny")
    for key, value in source.state_dict().items():
        assert torch.equal(model.state_dict()[key], value), key
    ids = torch.arange(0, 50)[None] * 113 % source.layout.vocab_size
    assert torch.equal(model(ids), source(ids))


def test_lora_pairs_are_merged_into_the_base_weight():
    w = torch.randn(6, 4)
    a, b = torch.randn(2, 4), torch.randn(6, 2)
    peft = {
        "language_model.base_model.model.model.layers.0.self_attn.q_proj.base_layer.weight": w,
        "language_model.base_model.model.model.layers.0.self_attn.q_proj.base_layer.bias": torch.ones(6),
        "language_model.base_model.model.model.layers.0.self_attn.q_proj.lora_A.default.weight": a,
        "language_model.base_model.model.model.layers.0.self_attn.q_proj.lora_B.default.weight": b,
        "mlp1.1.weight": torch.zeros(1),
    }
    merged = merge_lora(peft)
    assert set(merged) == {"language_model.model.layers.0.self_attn.q_proj.weight",
                           "language_model.model.layers.0.self_attn.q_proj.bias", "mlp1.1.weight"}
    torch.testing.assert_close(merged["language_model.model.layers.0.self_attn.q_proj.weight"], w + 2.0 * b @ a)
    with pytest.raises(CheckpointError, match="incomplete LoRA"):
        merge_lora({k: v for k, v in peft.items() if "lora_B" not in k})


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
    m1 = import_internvl(_write_internvl_dir(tmp_path / "lora", lora), name="tiny")
    m2 = import_internvl(_write_internvl_dir(tmp_path / "merged", merged), name="tiny")
    for k, v in m2.state_dict().items():
        torch.testing.assert_close(m1.state_dict()[k], v)


def test_missing_unexpected_and_misshaped_keys_are_listed_in_one_error(tmp_path, source):
    state = to_internvl_state(source, dtype=torch.float32)
    del state["language_model.model.layers.0.mlp.up_proj.weight"]
    state["vision_model.encoder.layers.0.attn.q_norm.weight"] = torch.ones(3)
    state["mlp1.1.bias"] = torch.zeros(5)
    with pytest.raises(CheckpointError) as err:
        import_internvl(_write_internvl_dir(tmp_path / "bad", state), name="tiny")
    msg = str(err.value)
    assert "missing (1): language_model.model.layers.0.mlp.up_proj.weight" in msg
    assert "unexpected (1): vision_model.encoder.layers.0.attn.q_norm.weight" in msg
    assert "wrong shape (1): mlp1.1.bias: (5,), expected (64,)" in msg


def test_directory_without_config_or_weights_is_refused(tmp_path):
    with pytest.raises(CheckpointError, match="no config.json"):
        import_internvl(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps(_tiny_internvl_config()))
    with pytest.raises(CheckpointError, match="no \\*.safetensors"):
        import_internvl(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"llm_config": {}}))
    with pytest.raises(ValueError, match="missing key"):
        import_internvl(tmp_path)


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
