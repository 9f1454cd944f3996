"""Model configuration: nested dataclasses, validated on construction, and presets as plain data.

`from_dict` keeps only known fields, so an upstream config.json with extra keys still loads.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

from linkvla.core.codebook import ActionCodebook
from linkvla.core.contract import GraphDims
from linkvla.core.schedule import N_PATH, N_SPEED, PlanSchedule
from linkvla.core.shipped import TINY_TEXT_VOCAB
from linkvla.core.vocab import TokenLayout


def _known(cls, d: dict) -> dict:
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in d.items() if k in names}


@dataclass(frozen=True)
class VisionConfig:
    """InternViT: a ViT with a class token, layer scale and no post-norm."""

    image_size: int = 448  # tile side in pixels
    patch_size: int = 14
    hidden: int = 1024
    layers: int = 24
    heads: int = 16
    mlp: int = 4096
    norm_eps: float = 1e-6
    qkv_bias: bool = True

    def __post_init__(self) -> None:
        if self.image_size % self.patch_size:
            raise ValueError(f"VisionConfig: image_size {self.image_size} must be a multiple of patch_size {self.patch_size}")
        if self.hidden % self.heads:
            raise ValueError(f"VisionConfig: hidden {self.hidden} must be divisible by heads {self.heads}")
        if self.layers < 1:
            raise ValueError(f"VisionConfig: layers must be >= 1, got {self.layers}")

    @property
    def grid(self) -> int:
        """Patches per side of a tile (32 for 448 / 14)."""
        return self.image_size // self.patch_size


@dataclass(frozen=True)
class LanguageConfig:
    """Qwen2 decoder: RMSNorm, grouped-query attention with q/k/v bias, RoPE, SwiGLU MLP, untied head."""

    hidden: int = 896
    layers: int = 24
    heads: int = 14
    kv_heads: int = 2
    intermediate: int = 4864
    rms_eps: float = 1e-6
    rope_theta: float = 1e6
    text_vocab: int = 151655  # rows of the base checkpoint's embedding, before the action tokens are added

    def __post_init__(self) -> None:
        if self.hidden % self.heads:
            raise ValueError(f"LanguageConfig: hidden {self.hidden} must be divisible by heads {self.heads}")
        if self.heads % self.kv_heads:
            raise ValueError(f"LanguageConfig: heads {self.heads} must be a multiple of kv_heads {self.kv_heads}")
        if (self.hidden // self.heads) % 2:
            raise ValueError("LanguageConfig: the head dimension must be even for rotary embeddings")
        if self.layers < 1 or self.text_vocab < 1:
            raise ValueError(f"LanguageConfig: layers and text_vocab must be >= 1, got {self.layers}, {self.text_vocab}")

    @property
    def head_dim(self) -> int:
        return self.hidden // self.heads


@dataclass(frozen=True)
class ActionConfig:
    """The action codebook and the trajectory lengths (paper, section 4.2).

    The grid's defaults are ActionCodebook's, so the paper's numbers are written in one place.
    """

    k: float = ActionCodebook.k
    x_range: tuple[float, float] = ActionCodebook.x_range
    y_range: tuple[float, float] = ActionCodebook.y_range
    step: float = ActionCodebook.step
    n_path: int = N_PATH  # path waypoints (linkvla.core.schedule, SimLingo's)
    n_speed: int = N_SPEED  # speed waypoints

    def __post_init__(self) -> None:
        object.__setattr__(self, "x_range", tuple(float(v) for v in self.x_range))
        object.__setattr__(self, "y_range", tuple(float(v) for v in self.y_range))
        if self.n_path < 1 or self.n_speed < 1:
            raise ValueError(f"ActionConfig: n_path and n_speed must be >= 1, got {self.n_path}, {self.n_speed}")
        self.codebook()  # validates k, ranges and step

    def codebook(self) -> ActionCodebook:
        return ActionCodebook(k=self.k, x_range=self.x_range, y_range=self.y_range, step=self.step)

    def schedule(self) -> PlanSchedule:
        return PlanSchedule(n_path=self.n_path, n_speed=self.n_speed)


@dataclass(frozen=True)
class LinkVLAConfig:
    name: str
    vision: VisionConfig = field(default_factory=VisionConfig)
    language: LanguageConfig = field(default_factory=LanguageConfig)
    action: ActionConfig = field(default_factory=ActionConfig)
    downsample_ratio: float = 0.5  # pixel shuffle: 2 x 2 patches -> one token
    tiles_per_frame: int = 2  # SimLingo: 2 x 1 dynamic tiles, no thumbnail

    def __post_init__(self) -> None:
        if self.downsample_ratio != 0.5:
            raise ValueError(f"LinkVLAConfig: only downsample_ratio 0.5 (InternVL2) is supported, got {self.downsample_ratio}")
        if self.vision.grid % 2:
            raise ValueError(f"LinkVLAConfig: the patch grid {self.vision.grid} must be even for pixel shuffle")
        if self.tiles_per_frame < 1:
            raise ValueError(f"LinkVLAConfig: tiles_per_frame must be >= 1, got {self.tiles_per_frame}")

    @property
    def tokens_per_tile(self) -> int:
        """Image tokens per tile after pixel shuffle (256 for InternVL2-1B)."""
        return (self.vision.grid // 2) ** 2

    @property
    def n_actions(self) -> int:
        """Action tokens per plan: path then speed waypoints (30)."""
        return self.action.n_path + self.action.n_speed

    @property
    def layout(self) -> TokenLayout:
        return TokenLayout(text_vocab=self.language.text_vocab, n_action=len(self.action.codebook()))

    def graph_dims(self) -> GraphDims:
        """What the ONNX contract table (linkvla.core.contract) needs of this config."""
        lc = self.language
        return GraphDims(tile_size=self.vision.image_size, hidden=lc.hidden, layers=lc.layers, kv_heads=lc.kv_heads,
                         head_dim=lc.head_dim, layout=self.layout, n_actions=self.n_actions)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "LinkVLAConfig":
        return cls(
            name=d["name"],
            vision=VisionConfig(**_known(VisionConfig, d.get("vision", {}))),
            language=LanguageConfig(**_known(LanguageConfig, d.get("language", {}))),
            action=ActionConfig(**_known(ActionConfig, d.get("action", {}))),
            **_known(cls, {k: v for k, v in d.items() if k in ("downsample_ratio", "tiles_per_frame")}),
        )

    @classmethod
    def from_internvl(cls, config_json: dict, name: str = "imported", action: ActionConfig | None = None) -> "LinkVLAConfig":
        """From an InternVL `internvl_chat` config.json (InternVL2-1B's is tests/data/internvl2-1b-config.json)."""
        try:
            v, t = config_json["vision_config"], config_json["llm_config"]
            vision = VisionConfig(
                image_size=int(config_json.get("force_image_size") or v["image_size"]),
                patch_size=v["patch_size"], hidden=v["hidden_size"], layers=v["num_hidden_layers"],
                heads=v["num_attention_heads"], mlp=v["intermediate_size"], norm_eps=v["layer_norm_eps"],
                qkv_bias=v.get("qkv_bias", True),
            )
            language = LanguageConfig(
                hidden=t["hidden_size"], layers=t["num_hidden_layers"], heads=t["num_attention_heads"],
                kv_heads=t["num_key_value_heads"], intermediate=t["intermediate_size"], rms_eps=t["rms_norm_eps"],
                rope_theta=t["rope_theta"], text_vocab=t["vocab_size"],
            )
        except KeyError as e:
            raise ValueError(f"config.json is not an InternVL `internvl_chat` config: missing key {e}") from None
        if v.get("qk_normalization") or v.get("norm_type", "layer_norm") != "layer_norm":
            raise ValueError("config.json: only InternViT-300M style vision (LayerNorm, no qk-norm) is supported")
        if t.get("tie_word_embeddings"):
            raise ValueError("config.json: InternVL2 has an untied lm_head; tied embeddings are not supported")
        return cls(name=name, vision=vision, language=language, action=action or ActionConfig(),
                   downsample_ratio=config_json.get("downsample_ratio", 0.5))


# Presets. internvl2-1b: OpenGVLab/InternVL2-1B's config.json (a copy: tests/data/internvl2-1b-config.json;
# docs/facts.md, "InternVL2-1B"), with the paper's action grid (section 4.2). tiny: the same structure, small
# enough to build, export and test in seconds on 2 cores; its text vocabulary is the shipped tiny tokenizer's.
PRESETS: dict[str, LinkVLAConfig] = {
    "internvl2-1b": LinkVLAConfig(name="internvl2-1b"),
    "tiny": LinkVLAConfig(
        name="tiny",
        vision=VisionConfig(image_size=112, patch_size=14, hidden=64, layers=2, heads=4, mlp=128),
        language=LanguageConfig(hidden=64, layers=2, heads=4, kv_heads=2, intermediate=128, text_vocab=TINY_TEXT_VOCAB),
    ),
}


def preset(name: str) -> LinkVLAConfig:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}") from None
