import dataclasses

import pytest
from linkvla.export import ActionConfig, LanguageConfig, LinkVLAConfig, VisionConfig, preset
from linkvla.export.config import PRESETS


def test_round_trip_through_dict_and_extra_keys_are_ignored():
    for cfg in PRESETS.values():
        d = cfg.to_dict()
        d["vision"]["some_future_field"] = 1
        d["unknown_top_level"] = "x"
        assert LinkVLAConfig.from_dict(d) == cfg


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: VisionConfig(image_size=100), "multiple of patch_size"),
        (lambda: VisionConfig(hidden=30, heads=4), "divisible by heads"),
        (lambda: LanguageConfig(heads=14, kv_heads=4), "multiple of kv_heads"),
        (lambda: ActionConfig(n_path=0), "n_path"),
        (lambda: ActionConfig(k=-1.0), "k must be > 0"),
        (lambda: LinkVLAConfig(name="x", downsample_ratio=0.25), "downsample_ratio"),
        (lambda: preset("internvl2-8b"), "choose one of"),
    ],
)
def test_invalid_configs_name_the_allowed_values(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_tiny_preset_matches_its_tokenizer(tiny_tokenizer):
    assert preset("tiny").language.text_vocab == tiny_tokenizer.get_vocab_size()


def test_tiny_tokenizer_file_is_what_the_builder_makes():
    from linkvla.core.shipped import TINY_TOKENIZER
    from linkvla.export.tokenizer import build_tiny_tokenizer

    rebuilt = build_tiny_tokenizer()
    shipped = TINY_TOKENIZER.read_text()
    assert rebuilt.to_str() == __import__("tokenizers").Tokenizer.from_str(shipped).to_str()


def test_configs_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        preset("tiny").vision.layers = 3
