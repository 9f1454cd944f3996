"""LoRA merging: PEFT pairs inside a checkpoint, and PEFT adapter directories read with their own
adapter_config.json, against peft's own merge_and_unload."""

import json

import pytest
import torch
from linkvla.apps.export import main as export_main
from linkvla.export import LinkVLA, init_weights, preset
from linkvla.export.checkpoint import import_internvl, to_internvl_state
from linkvla.export.keymap import internvl_key_map
from linkvla.export.lora import AdapterError, merge_lora, read_adapter
from published_layout import write_internvl_dir

LLM = "language_model."
TARGETS = ["q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj"]


def test_lora_pairs_inside_a_checkpoint_are_merged_with_internvls_scale():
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
    with pytest.raises(AdapterError, match="incomplete LoRA"):
        merge_lora({k: v for k, v in peft.items() if "lora_B" not in k})


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A tiny InternVL checkpoint in float32 (no rounding between the two merges) and its Qwen2 half in transformers."""
    transformers = pytest.importorskip("transformers", reason="transformers is in the dev extra")
    model = init_weights(LinkVLA(preset("tiny")), seed=11, std=0.2).eval()
    state = to_internvl_state(model, dtype=torch.float32)
    lc = model.cfg.language
    hf = transformers.Qwen2ForCausalLM(transformers.Qwen2Config(
        vocab_size=lc.text_vocab, hidden_size=lc.hidden, intermediate_size=lc.intermediate, num_hidden_layers=lc.layers,
        num_attention_heads=lc.heads, num_key_value_heads=lc.kv_heads, tie_word_embeddings=False))
    hf.load_state_dict({k[len(LLM):]: v for k, v in state.items() if k.startswith(LLM)}, strict=True)
    return write_internvl_dir(tmp_path_factory.mktemp("lora") / "base", state), hf


def _adapter(hf, path, seed=0, **lora):
    """A trained-looking PEFT adapter of `hf` saved in `path` -> peft's own merged state dict."""
    peft = pytest.importorskip("peft", reason="peft is in the dev extra")
    import copy

    wrapped = peft.get_peft_model(copy.deepcopy(hf), peft.LoraConfig(target_modules=TARGETS, **lora))
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in wrapped.named_parameters():
            if "lora_" in name or "modules_to_save" in name:  # lora_B starts at zero; make every term count
                p.copy_(torch.randn(p.shape, generator=gen) * 0.1)
    wrapped.save_pretrained(str(path))
    return wrapped.merge_and_unload().state_dict()


@pytest.mark.parametrize("lora", [dict(r=4, lora_alpha=24), dict(r=8, lora_alpha=16, use_rslora=True),
                                  dict(r=4, lora_alpha=8, modules_to_save=["lm_head"])],
                         ids=["alpha-6r", "rslora", "modules-to-save"])
def test_adapter_directory_merges_as_peft_does(base, tmp_path, lora):
    ckpt, hf = base
    want = _adapter(hf, tmp_path / "adapter", **lora)
    imported = import_internvl(ckpt, name="tiny", lora=tmp_path / "adapter")
    ours = imported.model.state_dict()
    compared = 0
    for our_key, theirs in internvl_key_map(imported.model.cfg).items():
        if theirs.startswith(LLM):
            got = ours[our_key][: imported.model.cfg.language.text_vocab] if our_key == "embed.weight" else ours[our_key]
            torch.testing.assert_close(got, want[theirs[len(LLM):]], atol=1e-6, rtol=0)
            compared += 1
    assert compared == len(want)
    info = imported.source["lora"]
    scale = lora["lora_alpha"] / (lora["r"] ** 0.5 if lora.get("use_rslora") else lora["r"])
    assert (info["r"], info["lora_alpha"], info["scale"], info["pairs"]) == (lora["r"], lora["lora_alpha"], scale, 7 * 2)
    assert info["modules_to_save"] == (["language_model.lm_head.weight"] if "modules_to_save" in lora else [])
    # and every targeted weight changed: an adapter read as a no-op would pass nothing above
    changed = {k for k, v in hf.state_dict().items() if not torch.equal(v, want[k])}
    assert len(changed) == 2 * 7 + ("modules_to_save" in lora)


def test_export_with_lora_records_it_and_check_reproduces_it(base, tmp_path, capsys):
    ckpt, hf = base
    _adapter(hf, tmp_path / "adapter", r=4, lora_alpha=12)
    assert export_main([str(ckpt), "--lora", str(tmp_path / "adapter"), "-o", str(tmp_path / "b")]) == 0
    source = json.loads((tmp_path / "b" / "bundle.json").read_text())["source"]
    assert source["lora"]["scale"] == 3.0 and source["action_rows"] == "drawn at import, seed 0"
    assert export_main(["--check", str(tmp_path / "b")]) == 0
    assert "PyTorch re-run of internvl model reproduces the golden outputs" in capsys.readouterr().out


def _config(path, **changes):
    config = json.loads((path / "adapter_config.json").read_text())
    config.update(changes)
    (path / "adapter_config.json").write_text(json.dumps(config))


def test_adapters_that_cannot_be_merged_exactly_are_refused(base, tmp_path, capsys):
    ckpt, hf = base
    _adapter(hf, tmp_path / "a", r=4, lora_alpha=8)
    for changes, message in ((dict(alpha_pattern={"q_proj": 16}), "alpha_pattern"), (dict(use_dora=True), "use_dora"),
                             (dict(bias="all"), "bias"), (dict(r=8), r"LoRA ranks \[4\] differ from r = 8"),
                             (dict(peft_type="IA3"), "only LORA adapters"), (dict(lora_alpha="x"), "a number `lora_alpha`")):
        _adapter(hf, tmp_path / "b", r=4, lora_alpha=8)
        _config(tmp_path / "b", **changes)
        with pytest.raises(AdapterError, match=message):
            read_adapter(tmp_path / "b")
    from linkvla.export.checkpoint import CheckpointError
    from safetensors.torch import load_file, save_file

    weights = load_file(str(tmp_path / "a" / "adapter_model.safetensors"))
    key = next(k for k in weights if k.endswith("layers.0.self_attn.q_proj.lora_B.weight"))
    weights[key.replace("layers.0.self_attn.q_proj", "layers.0.self_attn.k_proj")] = weights.pop(key)  # B of q on k
    weights[key.replace("lora_B", "lora_A").replace("q_proj", "k_proj")] = weights.pop(key.replace("lora_B", "lora_A"))
    save_file(weights, str(tmp_path / "a" / "adapter_model.safetensors"))
    with pytest.raises(CheckpointError, match="do not fit their weights"):
        import_internvl(ckpt, name="tiny", lora=tmp_path / "a")
    (tmp_path / "a" / "adapter_config.json").unlink()
    with pytest.raises(AdapterError, match="no adapter_config.json; expected a PEFT adapter directory"):
        read_adapter(tmp_path / "a")
    assert export_main(["--lora", str(tmp_path / "b"), "-o", str(tmp_path / "out")]) == 1
    assert "--lora merges an adapter into an InternVL2 checkpoint directory" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
