"""SimLingo (Renz et al., CVPR 2025): InternVL2-1B whose trajectories come from MLP heads, not action tokens.

Notation
    T   new tokens     P   cached tokens     A   model width (896)     V   text vocabulary (the base's 151,655)
    M   image tokens   R   route queries (20)   W   speed queries (10)   Q = R + W driving queries
    K   target points in the prompt (2), each (x, y) in metres, ego frame (x forward, y right)

What SimLingo's code does (docs/facts.md, "SimLingo's model"), and this module with it:
    prompt      InternVL's internlm2-chat turn, no system prompt; the image rows replace the <IMG_CONTEXT>
                embeddings, wp_encoder(target points) the two <TARGET_POINT> ones
    answer      greedy text decoding up to <|im_end|>, which stays in the sequence
    driving     the Q learned queries appended after prompt and answer, one causal pass; route_head and
                speed_wps_head map their hidden states to per-step offsets, summed cumulatively

SimLingo re-runs the whole sequence for every answer token; here the decoder keeps a KV cache (explicit input
and output, export/qwen2_decoder.py), which gives the same tokens (tests/export/test_simlingo.py).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import torch
from linkvla.core.contract import MlpDims
from torch import nn

from .config import LanguageConfig, VisionConfig, _known, preset
from .qwen2_decoder import Decoder, KVCache, causal_mask
from .vision import ImageEmbedder


@dataclass(frozen=True)
class DrivingHeadConfig:
    """The driving adaptor and the waypoint encoder (SimLingo, models/adaptors/adaptors.py; models/driving.py)."""

    n_path: int = 20  # DrivingAdaptor.future_waypoints: route points, 1 m apart
    n_speed: int = 10  # future_speed_waypoints: positions 0.25 s apart
    mlp_dim: int = 256  # DrivingAdaptor mlp_dim; the route head's first layer is twice as wide
    wp_hidden: tuple[int, int] = (256, 512)  # WaypointInputAdaptor hidden_size, hidden_size2 (driving.py)
    n_targets: int = 2  # <TARGET_POINT> slots: the next two route targets

    def __post_init__(self) -> None:
        object.__setattr__(self, "wp_hidden", tuple(int(v) for v in self.wp_hidden))
        if min(self.n_path, self.n_speed, self.mlp_dim, self.n_targets, *self.wp_hidden) < 1 or len(self.wp_hidden) != 2:
            raise ValueError(f"DrivingHeadConfig: every size must be >= 1 and wp_hidden two widths, got {self}")


@dataclass(frozen=True)
class SimLingoConfig:
    name: str
    vision: VisionConfig = field(default_factory=VisionConfig)
    language: LanguageConfig = field(default_factory=LanguageConfig)
    head: DrivingHeadConfig = field(default_factory=DrivingHeadConfig)
    downsample_ratio: float = 0.5  # pixel shuffle, as InternVL2
    tiles_per_frame: int = 2  # SimLingo's datamodule: NUM_IMAGE_PATCHES = 2, no thumbnail

    def __post_init__(self) -> None:
        if self.downsample_ratio != 0.5 or self.vision.grid % 2:
            raise ValueError("SimLingoConfig: InternVL2's pixel shuffle (downsample_ratio 0.5, an even patch grid) only")
        if self.tiles_per_frame < 1:
            raise ValueError(f"SimLingoConfig: tiles_per_frame must be >= 1, got {self.tiles_per_frame}")

    @property
    def tokens_per_tile(self) -> int:
        return (self.vision.grid // 2) ** 2

    def graph_dims(self) -> MlpDims:
        lc = self.language
        return MlpDims(tile_size=self.vision.image_size, hidden=lc.hidden, layers=lc.layers, kv_heads=lc.kv_heads,
                       head_dim=lc.head_dim, vocab=lc.text_vocab, n_path=self.head.n_path, n_speed=self.head.n_speed)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SimLingoConfig":
        return cls(name=d["name"], vision=VisionConfig(**_known(VisionConfig, d.get("vision", {}))),
                   language=LanguageConfig(**_known(LanguageConfig, d.get("language", {}))),
                   head=DrivingHeadConfig(**_known(DrivingHeadConfig, d.get("head", {}))),
                   **{k: d[k] for k in ("downsample_ratio", "tiles_per_frame") if k in d})


def simlingo_preset(name: str) -> SimLingoConfig:
    """A LinkVLA preset's backbone (export/config.py) with SimLingo's heads: the internvl2-1b variant is
    SimLingo's own sizes, the one the real-size benchmark exports with random weights."""
    base = preset(name)
    return SimLingoConfig(name=f"simlingo-{name}", vision=base.vision, language=base.language)


class WaypointEncoder(nn.Module):
    """(K, 2) metres -> (K, A): SimLingo's WaypointInputAdaptor, no input normalisation."""

    def __init__(self, cfg: SimLingoConfig):
        super().__init__()
        h1, h2 = cfg.head.wp_hidden
        self.mlp = nn.Sequential(nn.Linear(2, h1), nn.ReLU(), nn.Linear(h1, h2), nn.ReLU(), nn.Linear(h2, cfg.language.hidden))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        return self.mlp(points)


class DrivingHeads(nn.Module):
    """The Q queries, and the two MLPs that read their hidden states out as cumulative (x, y) offsets."""

    def __init__(self, cfg: SimLingoConfig):
        super().__init__()
        a, m, h = cfg.language.hidden, cfg.head.mlp_dim, cfg.head
        self.n_path = h.n_path
        self.query_path = nn.Parameter(torch.zeros(1, h.n_path, a))
        self.query_speed = nn.Parameter(torch.zeros(1, h.n_speed, a))
        self.route_head = nn.Sequential(nn.Linear(a, 2 * m), nn.SiLU(), nn.Linear(2 * m, m), nn.SiLU(), nn.Linear(m, 2, bias=False))
        self.speed_head = nn.Sequential(nn.Linear(a, m), nn.SiLU(), nn.Linear(m, 2, bias=False))

    def queries(self) -> torch.Tensor:
        return torch.cat([self.query_path, self.query_speed], dim=1)  # (1, Q, A): route first, as SimLingo's order

    def forward(self, hidden: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """hidden (B, Q, A) at the queries -> path (B, R, 2), speed waypoints (B, W, 2)."""
        route, speed = hidden[:, : self.n_path], hidden[:, self.n_path :]
        return self.route_head(route).cumsum(1), self.speed_head(speed).cumsum(1)


class SimLingo(nn.Module):
    def __init__(self, cfg: SimLingoConfig):
        super().__init__()
        self.cfg = cfg
        a = cfg.language.hidden
        self.vision = ImageEmbedder(cfg)
        self.embed = nn.Embedding(cfg.language.text_vocab, a)
        self.decoder = Decoder(cfg.language)
        self.head_text = nn.Linear(a, cfg.language.text_vocab, bias=False)
        self.wp_encoder = WaypointEncoder(cfg)
        self.driving = DrivingHeads(cfg)

    @staticmethod
    def parameter_shapes(cfg: SimLingoConfig) -> dict[str, tuple[int, ...]]:
        with torch.device("meta"):
            return {k: tuple(v.shape) for k, v in SimLingo(cfg).state_dict().items()}

    def embed_prompt(self, ids, image_embeds, image_positions, target_points, target_positions) -> torch.Tensor:
        """ids (1, T), image rows (M, A) at image_positions (M,), target points (K, 2) at target_positions (K,)
        -> (1, T, A). Ids past the embedding (the <TARGET_POINT> token SimLingo adds to the tokenizer) are
        clamped to its last row, as SimLingo's LanguageAdaptor does, and then replaced."""
        x = self.embed(ids.clamp(max=self.cfg.language.text_vocab - 1))  # (1, T, A)
        x = x.index_copy(1, image_positions, image_embeds[None])  # (1, T, A)
        return x.index_copy(1, target_positions, self.wp_encoder(target_points)[None])  # (1, T, A)

    def step(self, embeds: torch.Tensor, start: int, past: KVCache) -> tuple[torch.Tensor, KVCache]:
        """Causal decoder pass over T embeddings at positions start.. -> hidden (1, T, A), present."""
        t, p = embeds.shape[1], past[0][0].shape[2]
        positions = torch.arange(start, start + t)[None]  # (1, T)
        return self.decoder(embeds, positions, causal_mask(t, p), past)


def init_simlingo(model: SimLingo, seed: int = 0, std: float = 0.02) -> SimLingo:
    """Deterministic random weights (the real-size benchmark's SimLingo-head bundle)."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in sorted(model.named_parameters()):
            if name.endswith(("ls1", "ls2")):
                p.fill_(0.1)
            elif "norm" in name and name.endswith("weight"):
                p.fill_(1.0)
            else:
                p.normal_(0.0, std, generator=gen)
    return model
