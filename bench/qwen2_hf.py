"""The decoder of a random-weight preset as a Hugging Face Qwen2 directory: the input of the peers' own tools.

onnxruntime-genai's model builder and transformers read a Hugging Face directory. The weights are exactly the
preset's from its seed, which is what the cached random real-size bundles hold (to_internvl_state of that model
with the `language_model.` prefix dropped: 629,663,872 parameters at internvl2-1b, float32), and config.json is
InternVL2-1B's llm_config (tests/data/internvl2-1b-config.json, docs/facts.md).
"""

from __future__ import annotations

import json
from pathlib import Path

from .common import BenchError

CONFIG = Path(__file__).resolve().parents[1] / "tests" / "data" / "internvl2-1b-config.json"
KEYS = ("hidden_size", "intermediate_size", "num_hidden_layers", "num_attention_heads", "num_key_value_heads",
        "rms_norm_eps", "rope_theta", "vocab_size", "max_position_embeddings", "bos_token_id", "eos_token_id", "hidden_act")


def write_qwen2_hf(out: Path, preset_name: str = "internvl2-1b", seed: int = 0) -> Path:
    if not CONFIG.is_file():
        raise BenchError(f"the Qwen2 config {CONFIG} is not here: run linkvla-bench from a checkout of linkvla-edge")
    import torch
    from linkvla.export import LinkVLA, init_weights, preset
    from linkvla.export.checkpoint import to_internvl_state
    from safetensors.torch import save_file

    out.mkdir(parents=True, exist_ok=True)
    model = init_weights(LinkVLA(preset(preset_name)), seed=seed).eval()
    state = to_internvl_state(model, dtype=torch.float32)
    save_file({k[len("language_model."):]: v for k, v in state.items() if k.startswith("language_model.")},
              str(out / "model.safetensors"))
    llm = json.loads(CONFIG.read_text())["llm_config"]
    config = {k: llm[k] for k in KEYS}
    config.update(architectures=["Qwen2ForCausalLM"], model_type="qwen2", tie_word_embeddings=False,
                  torch_dtype="float32", use_sliding_window=False)
    (out / "config.json").write_text(json.dumps(config, indent=1))
    return out
