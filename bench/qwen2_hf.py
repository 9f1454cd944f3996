"""Writes the decoder of the random real-size model as a Hugging Face Qwen2 directory, for the peer benchmarks.

    .venv/bin/python profiles/make_qwen2_hf.py OUT_DIR

The weights are exactly those of the `internvl2-1b` preset from seed 0, which is what the cached random
real-size bundles hold: to_internvl_state of that model with the `language_model.` prefix dropped
(629,663,872 parameters, float32), and a config.json built from InternVL2-1B's llm_config.
"""

import json
import sys
from pathlib import Path

import torch
from linkvla.export import LinkVLA, init_weights, preset
from linkvla.export.checkpoint import to_internvl_state
from safetensors.torch import save_file

CONFIG = Path(__file__).resolve().parents[1] / "tests" / "data" / "internvl2-1b-config.json"
KEYS = ("hidden_size", "intermediate_size", "num_hidden_layers", "num_attention_heads", "num_key_value_heads",
        "rms_norm_eps", "rope_theta", "vocab_size", "max_position_embeddings", "bos_token_id", "eos_token_id", "hidden_act")


def main() -> None:
    out = Path(sys.argv[1])
    out.mkdir(parents=True, exist_ok=True)
    model = init_weights(LinkVLA(preset("internvl2-1b")), seed=0).eval()
    state = to_internvl_state(model, dtype=torch.float32)
    save_file({k[len("language_model."):]: v for k, v in state.items() if k.startswith("language_model.")},
              str(out / "model.safetensors"))
    llm = json.loads(CONFIG.read_text())["llm_config"]
    config = {k: llm[k] for k in KEYS}
    config.update(architectures=["Qwen2ForCausalLM"], model_type="qwen2", tie_word_embeddings=False,
                  torch_dtype="float32", use_sliding_window=False)
    (out / "config.json").write_text(json.dumps(config, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
