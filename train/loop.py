"""The training loop: AdamW with warm-up and cosine decay over a fixed number of steps, resumable.

A run directory holds
    state.pt       model, optimiser, step, the grounding heads (train.grounding, train.motion): what --resume
                   continues from
    loss.jsonl     one line per logged step: the loss terms, learning rate, seconds since the start
    checkpoint/    the toolkit's checkpoint (linkvla.json, model.safetensors, tokenizer.json), which
                   linkvla-export reads; written at the end and every `save_every` steps
Each step draws its scenes and sequences from a generator seeded by (seed, step), so a resumed run takes
the same batches as an uninterrupted one.

Data-parallel under torchrun (`torchrun --nproc-per-node N -m linkvla.apps.train ...`; docs/training.md):
every rank draws the same whole batch and trains on its 1/N share of the rows, in DistributedDataParallel
over gloo (the loop runs on CPUs). Each loss term is the share's sum over the whole batch's count of positions,
so the averaged gradient is the whole batch's, and N ranks give the weights one process gives with the
same --batch. Rank 0 writes the run directory.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from linkvla.core.prompt import load_tokenizer
from linkvla.export.checkpoint import save_checkpoint
from linkvla.export.config import LinkVLAConfig, preset
from linkvla.export.model import LinkVLA, init_weights
from linkvla.profiling.report import cpu, revision
from linkvla.sim.recovery import P_CRAWL
from linkvla.sim.scene import V_MAX
from linkvla.sim.seeds import (
    HAZARD_TRAIN_SEED,
    REACTIONS,
    RECOVERY_TRAIN_SEED,
    WORLD_TRAIN_SEED,
    recovery_training_scenes,
)
from linkvla.sim.world_views import world_training_views

from .action_init import ACTION_INITS, init_action_embeddings
from .allocator import keep_freed_memory
from .data import HazardSearch, ScenePool, build_pool
from .flags import flag
from .grounding import GroundingHead
from .motion import LastLayerInput, MotionHead
from .objectives import LossConfig, SoftLabel, hidden_states, losses, position_counts
from .sequences import SequenceOptions, Vocabulary, collate, make_sequence


@dataclass(frozen=True)
class Ranks:
    """This process's place in a torchrun job (RANK, WORLD_SIZE); one process: rank 0 of 1."""

    rank: int = 0
    world: int = 1

    @classmethod
    def from_env(cls) -> "Ranks":
        return cls(int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1")))

    @property
    def main(self) -> bool:
        return self.rank == 0


class LossModule(torch.nn.Module):
    """The model and its objectives as one forward, the unit DistributedDataParallel wraps."""

    def __init__(self, model: LinkVLA, loss: LossConfig, soft: SoftLabel | None, grounding: GroundingHead | None,
                 fused: bool = True, motion: MotionHead | None = None):
        super().__init__()
        self.model, self.loss, self.soft, self.grounding, self.fused = model, loss, soft, grounding, fused
        self.motion = motion
        self._stream = LastLayerInput(model.decoder.layers) if motion is not None else None

    def forward(self, batch, pixels: torch.Tensor, labels: torch.Tensor,
                counts: dict[str, int] | None) -> dict[str, torch.Tensor]:
        image = self.model.vision(pixels)  # (B*M, A)
        out = losses(self.model, hidden_states(self.model, batch, image), batch, self.loss, self.soft, counts, self.fused)
        if self.grounding is not None:
            out["grounding"] = self.grounding.loss(image, labels, counts["grounding"] if counts else labels.numel())
            out["total"] = out["total"] + self.loss.grounding_weight * out["grounding"]
        if self.motion is not None:
            count = counts["motion"] if counts else len(batch.motion_target)
            out["motion"] = self.motion.loss(self._stream.take(), batch.motion_at, batch.motion_target, count)
            out["total"] = out["total"] + self.loss.motion_weight * out["motion"]
        return out


KERNELS = ("fused", "reference")


@dataclass(frozen=True)
class TrainConfig:
    preset: str = "tiny"
    scenes: int = field(default=12000, metadata=flag("training scenes, seeds 0..N-1 (default {default})"))
    # Drawn by chance the hazard scenes (sim.seeds.hazard_training_scenes) are under 2 % of the pool, too few for
    # the model to learn that the picture, not the words, decides to brake. 2,000 since the world views came: with
    # 1,000 the candidates hit 15-17 cars in 50 closed-loop routes, with 2,000 four
    # (docs/notebook/2026-12-22-closed-loop-recipes.md)
    hazards: int = field(default=2000, metadata=flag(
        "extra scenes without instruction per stop-line / lead-car hazard (default {default})"))
    # Labelled with the way back (seeds from RECOVERY_TRAIN_SEED): closed loop drifts and slows the car into views
    # the centred scenes never show (docs/drive.md). 0 in the default's recipe.
    recovery: int = field(default=0, metadata=flag(
        "scenes seen from off the lane centre, some at a crawl (sim/recovery.py; default {default})"))
    # > 0: the scenes start from standstill. The hazard scenes are the same either way: they are the ones where
    # braking decides. 0, as in the default's recipe.
    free_speed: float = field(default=0.0, metadata=flag(
        "m/s the scenes' careful driver, lane changes and drives towards an object speed up to on a free road, the "
        "scenes then from standstill (sim.scene.free_road); 0 keeps the speed (default {default:g})"))
    # World seeds from WORLD_TRAIN_SEED on, with noise in what the car executes: the roads, traffic, drift and lost
    # speed the loop shows and the scenes do not. Without them the default drove at DS 55 where the expert drives
    # at 98 (docs/drive.md).
    world_views: int = field(default=4000, metadata=flag(
        "frames of the closed-loop world's own routes, driven by the expert with noise and labelled with its clean "
        "plan (sim/world_views.py; default {default})"))
    # These twins come on top of world_views. Without them the views cost the open loop's speed families 5 points
    # (the same notebook page).
    world_dreams: float = field(default=1.0, metadata=flag(
        "probability that a world view on a clear road comes again, told to slow as the world did not "
        "(sim/world_views.py, speed dreams; default {default:g})"))
    # Under an order that leaves the speed to the road (change lanes, drive towards an object); these too come on
    # top of world_views. Without them a fault that brought the car to a stand under such an order left it
    # standing for good; at 0.25 the extra frames under objects orders drove the car onto the object
    # (docs/notebook/2026-12-22-closed-loop-recipes.md, "Drive-off views").
    world_drive_offs: float = field(default=0.05, metadata=flag(
        "probability that a camera frame under a lane change or an objects order is also kept at a crawl, labelled "
        "with the drive-off (sim/world_views.py; default {default:g})"))
    recovery_crawl: float = field(default=P_CRAWL, metadata=flag(
        "share of the recovery scenes at a crawl, 0 .. 1 m/s (default {default})"))
    # 5,000 since 2026-12-17 (late): 33-36 min on 2 cores against 39-42 at 6,000, with every open-loop C2F target
    # (objects >= 85 %, mean >= 92 %, scene reactions >= 85 %) still met; what it cost (the AR plans' stop line once
    # quantized) is in docs/model-card.md
    steps: int = field(default=5000, metadata=flag("optimiser steps (default {default})"))
    batch: int = field(default=32, metadata=flag("sequences per step (default {default})"))
    lr: float = field(default=2e-3, metadata=flag("peak learning rate (default {default})"))
    warmup: int = 200
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    seed: int = field(default=0, metadata=flag("initialisation and batch-order seed"))
    init_std: float = 0.02
    # The vision tower starts from nothing and learns only from what the plans and words need of the picture
    # (an object's side, a stop line), a small share of every batch; a larger step lets it keep up.
    vision_lr_scale: float = 1.0
    threads: int = field(default=2, metadata=flag(
        "torch threads, and threads that render the scene pool (default {default})"))
    log_every: int = 25
    save_every: int = 500
    time_limit_s: float = 0.0  # > 0: stop (resumably) after this long, whatever `steps` says
    kernels: str = field(default="fused", metadata=flag(
        "how the action term, attention and AdamW are computed (default {default}): fused, in fewer passes; "
        "reference, autograd's written-out forms, as the default before 2026-12-17 was trained (the same functions, "
        "not the same bits; docs/training.md)", choices=KERNELS))
    # Its one full run with geometric was not adopted (docs/model-card.md)
    action_init: str = field(default="random", metadata=flag(
        "how the action tokens' embedding rows start (default {default}): random, as every other row; geometric, as "
        "sinusoids of their cells' place on the ground (docs/training.md)", choices=ACTION_INITS))
    loss: LossConfig = field(default_factory=LossConfig)
    sequences: SequenceOptions = field(default_factory=SequenceOptions)

    def __post_init__(self) -> None:
        if self.scenes < 1 or self.steps < 1 or self.batch < 1 or self.lr <= 0:
            raise ValueError(f"TrainConfig: scenes, steps, batch must be >= 1 and lr > 0, got {self}")
        if self.kernels not in KERNELS:
            raise ValueError(f"TrainConfig: kernels must be one of {KERNELS}, got {self.kernels!r}")
        if self.action_init not in ACTION_INITS:
            raise ValueError(f"TrainConfig: action_init must be one of {ACTION_INITS}, got {self.action_init!r}")
        if not 0.0 <= self.recovery_crawl <= 1.0:
            raise ValueError(f"TrainConfig: recovery_crawl is a share, 0 .. 1, got {self.recovery_crawl}")
        if not 0.0 <= self.free_speed <= V_MAX:
            raise ValueError(f"TrainConfig: free_speed is 0 (keep the speed) or a speed up to {V_MAX} m/s, got {self.free_speed}")
        if self.recovery < 0 or (self.recovery and self.scenes > RECOVERY_TRAIN_SEED):
            raise ValueError(f"TrainConfig: recovery must be >= 0, and with it scenes <= {RECOVERY_TRAIN_SEED} (the "
                             f"recovery scenes' seeds start there), got recovery={self.recovery}, scenes={self.scenes}")
        if self.world_views < 0:
            raise ValueError(f"TrainConfig: world_views must be >= 0, got {self.world_views}")
        if not 0.0 <= self.world_dreams <= 1.0:
            raise ValueError(f"TrainConfig: world_dreams is a probability, 0 .. 1, got {self.world_dreams}")
        if not 0.0 <= self.world_drive_offs <= 1.0:
            raise ValueError(f"TrainConfig: world_drive_offs is a probability, 0 .. 1, got {self.world_drive_offs}")
        if self.hazards < 0 or self.scenes > HAZARD_TRAIN_SEED:
            raise ValueError(f"TrainConfig: hazards must be >= 0 and scenes <= {HAZARD_TRAIN_SEED} (the hazard scenes' "
                             f"seeds start there), got hazards={self.hazards}, scenes={self.scenes}")

    @property
    def fused(self) -> bool:
        return self.kernels == "fused"

    @property
    def scene_free_speed(self) -> float | None:
        """free_speed as sim.scene.sample_scene takes it."""
        return self.free_speed or None

    @property
    def pool_size(self) -> int:
        """Scenes and views in the pool, less the world views' speed dreams and drive-off views, whose numbers are
        known once drawn."""
        return self.scenes + len(REACTIONS) * self.hazards + self.recovery + self.world_views

    def to_dict(self) -> dict:
        return asdict(self)

    def recipe(self) -> dict:
        """The fields that decide the weights; a resumed run may change the others (time limit, logging)."""
        return {k: v for k, v in self.to_dict().items() if k not in ("time_limit_s", "threads", "log_every", "save_every")}

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        d = dict(d)
        d.setdefault("hazards", 0)  # saved before the field existed: trained without hazard scenes
        d.setdefault("recovery", 0)  # likewise: without recovery views
        d.setdefault("recovery_crawl", 0.3)  # likewise: the share every recovery run had before the field
        d.setdefault("free_speed", 0.0)  # likewise: the careful driver kept its speed
        d.setdefault("world_views", 0)  # likewise: without views of the world's routes
        d.setdefault("world_dreams", 0.0)  # likewise: without their speed dreams
        d.setdefault("world_drive_offs", 0.0)  # likewise: without drive-off views
        d.setdefault("kernels", "reference")  # likewise: before the fused kernels
        d.setdefault("action_init", "random")  # likewise: before the geometric action rows
        loss = {"grounding_weight": 0.0, "motion_weight": 0.0, **d.pop("loss", {})}  # likewise: without those terms
        return cls(loss=LossConfig(**loss), sequences=SequenceOptions(**d.pop("sequences", {})), **d)


def saved_config(run: Path) -> TrainConfig:
    """The configuration the run in `run` was saved with (its state.pt)."""
    return TrainConfig.from_dict(torch.load(Path(run) / "state.pt", map_location="cpu", weights_only=True)["config"])


def same_recipe(saved: TrainConfig, given: TrainConfig, run: Path) -> None:
    """ValueError naming the fields where `given` would train other weights than the run `saved` began."""
    def flat(cfg: TrainConfig) -> dict:
        return {f"{k}.{kk}" if isinstance(v, dict) else k: vv for k, v in cfg.recipe().items()
                for kk, vv in (v.items() if isinstance(v, dict) else [(None, v)])}

    a, b = flat(saved), flat(given)
    differ = [f"{k} (saved {a[k]!r}, given {b[k]!r})" for k in a if a[k] != b[k]]
    if differ:
        raise ValueError(f"{run}: --resume with a different configuration: {'; '.join(differ)}. Resume with the run's "
                         f"own settings (linkvla-train takes them from the run when no flag is given) or start a new run")


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """Linear warm-up to cfg.lr, then cosine decay to a tenth of it at cfg.steps."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    u = min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * u)))


@dataclass
class Trainer:
    cfg: TrainConfig
    model: LinkVLA
    vocab: Vocabulary
    pool: ScenePool
    tokenizer_file: Path
    optimizer: torch.optim.Optimizer
    step: int = 0
    soft: SoftLabel | None = None
    last: dict = field(default_factory=dict)  # the latest logged loss terms
    ranks: Ranks = field(default_factory=Ranks)
    forward: torch.nn.Module | None = None  # LossModule, wrapped in DistributedDataParallel across ranks
    grounding: GroundingHead | None = None  # trained with the model, not part of its checkpoint
    motion: MotionHead | None = None  # likewise

    @classmethod
    def create(cls, cfg: TrainConfig, tokenizer_file: Path, model_cfg: LinkVLAConfig | None = None,
               progress: Callable[[int], None] | None = None) -> "Trainer":
        torch.manual_seed(cfg.seed)
        mcfg = model_cfg or preset(cfg.preset)
        model = init_action_embeddings(init_weights(LinkVLA(mcfg), seed=cfg.seed, std=cfg.init_std), cfg.action_init)
        model = model.fuse_training_attention(cfg.fused).train()
        tokenizer = load_tokenizer(tokenizer_file)
        if tokenizer.get_vocab_size(with_added_tokens=True) != mcfg.language.text_vocab:
            raise ValueError(f"tokenizer {tokenizer_file} has {tokenizer.get_vocab_size(with_added_tokens=True)} tokens, "
                             f"the {mcfg.name} preset expects text_vocab {mcfg.language.text_vocab}")
        vocab = Vocabulary(tokenizer=tokenizer, layout=model.layout, codebook=model.codebook, schedule=model.schedule,
                           n_image_tokens=mcfg.tiles_per_frame * mcfg.tokens_per_tile)
        grounding = GroundingHead(mcfg.language.hidden, cfg.loss.grounding_class_weight) if cfg.loss.grounding_weight else None
        motion = MotionHead(mcfg.language.hidden) if cfg.loss.motion_weight else None
        named = [*model.named_parameters(), *(grounding.named_parameters(prefix="grounding") if grounding else ()),
                 *(motion.named_parameters(prefix="motion") if motion else ())]
        groups: dict[tuple[bool, bool], list] = {}
        for n, p in named:  # (decays, vision): matrices but not embeddings decay
            groups.setdefault((p.ndim >= 2 and "embed" not in n, n.startswith("vision.")), []).append(p)
        opt = torch.optim.AdamW([{"params": ps, "weight_decay": cfg.weight_decay if decays else 0.0,
                                  "lr_scale": cfg.vision_lr_scale if vision else 1.0}
                                 for (decays, vision), ps in sorted(groups.items())], lr=cfg.lr, betas=(0.9, 0.95),
                                fused=cfg.fused)  # one kernel over all tensors instead of a Python loop over them
        def fits(points: np.ndarray) -> bool:
            return not model.codebook.encode(points, report=True).n_clamped

        # the hazard scenes are searched for while the ordinary ones render; a thread per core renders
        with HazardSearch(cfg.hazards) if cfg.hazards else nullcontext(()) as extra:
            pool = build_pool(mcfg, range(cfg.scenes), progress, extra, workers=cfg.threads,
                              also=recovery_training_scenes(cfg.recovery, cfg.recovery_crawl, cfg.scene_free_speed),
                              free_speed=cfg.scene_free_speed, views=world_training_views(cfg.world_views, fits, cfg.world_dreams,
                                                                         cfg.world_drive_offs))
        soft = SoftLabel(model.codebook, cfg.loss.sigma, cfg.loss.radius) if cfg.loss.soft_labels else None
        return cls(cfg=cfg, model=model, vocab=vocab, pool=pool, tokenizer_file=Path(tokenizer_file), optimizer=opt, soft=soft,
                   grounding=grounding, motion=motion)

    def batch(self, step: int):
        """(this rank's rows of the step's batch, their tiles, their grounding labels, the whole batch's
        position counts or None)."""
        rng = np.random.default_rng((self.cfg.seed, step))
        idx = rng.integers(len(self.pool.scenes), size=self.cfg.batch)
        seqs = [make_sequence(self.pool.scenes[i], self.vocab, rng, self.cfg.sequences) for i in idx]
        pad, counts = self.vocab.special.endoftext, None
        if self.ranks.world > 1:
            counts = position_counts(collate(seqs, pad_id=pad))
            share = self.cfg.batch // self.ranks.world
            rows = slice(self.ranks.rank * share, (self.ranks.rank + 1) * share)
            idx, seqs = idx[rows], seqs[rows]
        # torch widens float16 to float32 with vector instructions on its threads, numpy element by element
        # on one: the same values, faster (docs/training.md, the loop)
        pixels = torch.from_numpy(self.pool.tiles[idx]).float().flatten(0, 1)  # (B*N, 3, S, S)
        return collate(seqs, pad_id=pad), pixels, torch.from_numpy(self.pool.labels[idx]), counts

    def loss_module(self) -> LossModule:
        return LossModule(self.model, self.cfg.loss, self.soft, self.grounding, fused=self.cfg.fused, motion=self.motion)

    def train_step(self) -> dict[str, float]:
        batch, pixels, labels, counts = self.batch(self.step)
        for group in self.optimizer.param_groups:
            group["lr"] = learning_rate(self.cfg, self.step) * group["lr_scale"]
        if self.forward is None:
            self.forward = self.loss_module()
        out = self.forward(batch, pixels, labels, counts)
        self.optimizer.zero_grad(set_to_none=True)
        # DistributedDataParallel averages the ranks' gradients; their terms add up to the batch's mean
        (out["total"] * self.ranks.world).backward()
        if self.ranks.world > 1:  # the logged terms: the whole batch's, summed over the ranks
            import torch.distributed as dist

            names = sorted(out)
            summed = torch.stack([out[k].detach() for k in names])
            dist.all_reduce(summed)
            out = dict(zip(names, summed, strict=True))
        torch.nn.utils.clip_grad_norm_(self.forward.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        self.step += 1
        return {k: float(v.detach()) for k, v in out.items()} | {"lr": learning_rate(self.cfg, self.step - 1)}

    # ---- run directory -----------------------------------------------------------------------------
    def save(self, run: Path) -> Path:
        if not self.ranks.main:  # every rank holds the same weights; one writes them
            self._barrier()
            return run / "checkpoint"
        run.mkdir(parents=True, exist_ok=True)
        tmp = run / "state.pt.tmp"
        torch.save({"step": self.step, "model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                    "config": self.cfg.to_dict(), "grounding": self.grounding.state_dict() if self.grounding else None,
                    "motion": self.motion.state_dict() if self.motion else None}, tmp)
        tmp.replace(run / "state.pt")  # a kill mid-save leaves the previous state whole
        training = {"summary": f"linkvla-train: {self.step} of {self.cfg.steps} steps of batch {self.cfg.batch} on "
                               f"{self.cfg.scenes} synthetic scenes (linkvla.sim, seeds 0..{self.cfg.scenes - 1})"
                               + (f" and {self.cfg.hazards} per scene-reaction hazard from seed {HAZARD_TRAIN_SEED} on"
                                  if self.cfg.hazards else "")
                               + (f" and {self.cfg.recovery} seen off the lane centre from seed {RECOVERY_TRAIN_SEED} on"
                                  if self.cfg.recovery else "")
                               + (f", the careful driver at {self.cfg.free_speed:g} m/s on a free road" if self.cfg.free_speed else "")
                               + (f", and {self.cfg.world_views} views of the world's routes from world seed "
                                  f"{WORLD_TRAIN_SEED} on" if self.cfg.world_views else "")
                               + (f", each on a clear road dreamt again, told to slow, with probability "
                                  f"{self.cfg.world_dreams:g}" if self.cfg.world_views and self.cfg.world_dreams else "")
                               + (f", and their frames under a lane change or an objects order seen at a crawl with "
                                  f"probability {self.cfg.world_drive_offs:g}"
                                  if self.cfg.world_views and self.cfg.world_drive_offs else ""),
                    "step": self.step, "config": self.cfg.to_dict(), "last": self.last}
        path = save_checkpoint(self.model.eval(), run / "checkpoint", self.tokenizer_file, training=training)
        self._barrier()
        return path

    def _barrier(self) -> None:
        if self.ranks.world > 1:
            import torch.distributed as dist

            dist.barrier()

    def load(self, run: Path) -> None:
        state = torch.load(run / "state.pt", map_location="cpu", weights_only=True)
        same_recipe(TrainConfig.from_dict(state["config"]), self.cfg, run)
        self.model.load_state_dict(state["model"])
        if self.grounding is not None:
            self.grounding.load_state_dict(state["grounding"])
        if self.motion is not None:
            self.motion.load_state_dict(state["motion"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = int(state["step"])


def train(cfg: TrainConfig, run: Path, tokenizer_file: Path, *, resume: bool = False, model_cfg: LinkVLAConfig | None = None,
          bar: Callable[..., object] | None = None) -> Trainer:
    """Train (or continue) a run; returns the trainer after its last step. `bar`: a tqdm-like factory.
    Under torchrun each rank calls this; see the module docstring. Sets this process's allocator to keep
    freed memory (train.allocator), for good: the process stays at its peak resident memory afterwards."""
    torch.set_num_threads(cfg.threads)
    allocator = keep_freed_memory()  # train.allocator says why; None: set
    run = Path(run)
    ranks = Ranks.from_env()
    if ranks.world > 1 and cfg.batch % ranks.world:
        raise ValueError(f"--batch {cfg.batch} must split evenly over the {ranks.world} ranks")
    if (run / "state.pt").exists() and not resume:
        raise FileExistsError(f"{run} already holds a run; pass --resume to continue it or choose another directory")
    if ranks.world > 1:
        import torch.distributed as dist

        dist.init_process_group("gloo")  # the loop keeps its tensors on the CPU (docs/training.md: GPUs need nccl and placement)
    try:
        return _train(cfg, run, tokenizer_file, ranks, resume=resume, model_cfg=model_cfg, bar=bar if ranks.main else None,
                      allocator=allocator)
    finally:
        if ranks.world > 1:
            dist.destroy_process_group()


def _forget_logged_after(log: Path, step: int) -> None:
    """Drop the loss log's lines after `step`, the saved state's: a run killed between two saves logged steps
    that the resumed run trains and logs again, and the log should hold each step once."""
    if log.exists():
        lines = log.read_text().splitlines(keepends=True)
        kept = [line for line in lines if json.loads(line)["step"] <= step]
        if len(kept) < len(lines):
            log.write_text("".join(kept))


def _out_of_time(cfg: TrainConfig, start: float, ranks: Ranks) -> bool:
    """Past --minutes; across ranks, as soon as any rank is (they must stop at the same step)."""
    late = bool(cfg.time_limit_s) and time.perf_counter() - start > cfg.time_limit_s
    if ranks.world > 1 and cfg.time_limit_s:
        import torch.distributed as dist

        flag = torch.tensor([float(late)])
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        late = bool(flag.item())
    return late


def _train(cfg: TrainConfig, run: Path, tokenizer_file: Path, ranks: Ranks, *, resume: bool, model_cfg, bar,
           allocator: str | None) -> Trainer:
    start = time.perf_counter()
    resuming = resume and (run / "state.pt").exists()
    if resuming:  # before the pool's minutes are spent
        same_recipe(saved_config(run), cfg, run)
    pool_bar = bar(total=cfg.pool_size, desc="scenes", unit="scene") if bar else None
    trainer = Trainer.create(cfg, tokenizer_file, model_cfg, progress=pool_bar.update if pool_bar else None)
    if pool_bar:
        pool_bar.close()
    trainer.ranks = ranks
    if resuming:
        trainer.load(run)
        if ranks.main:
            _forget_logged_after(run / "loss.jsonl", trainer.step)
    if ranks.world > 1:
        from torch.nn.parallel import DistributedDataParallel

        # find_unused_parameters: a share without text positions leaves the text head out of its graph
        trainer.forward = DistributedDataParallel(trainer.loss_module(), find_unused_parameters=True)
    if ranks.main:
        run.mkdir(parents=True, exist_ok=True)
        kept = "glibc keeps freed memory" if allocator is None else f"allocator as the platform sets it: {allocator}"
        # what made the run beside what it was asked: the code, the CPU and the pool as drawn, which holds the world
        # views' twins on top of cfg.pool_size
        made = {"revision": revision(), "cpu": cpu(), "pool": len(trainer.pool.scenes)}
        (run / "train.json").write_text(json.dumps({**cfg.to_dict(), "ranks": ranks.world, "allocator": kept, **made},
                                                   indent=2) + "\n")
    step_bar = bar(total=cfg.steps, initial=trainer.step, desc="train", unit="step") if bar else None
    with open(run / "loss.jsonl" if ranks.main else os.devnull, "a") as log:
        while trainer.step < cfg.steps:
            trainer.model.train()
            terms = trainer.train_step()
            if trainer.step % cfg.log_every == 0 or trainer.step == cfg.steps:
                trainer.last = {"step": trainer.step, **{k: round(v, 5) for k, v in terms.items()},
                                "elapsed_s": round(time.perf_counter() - start, 1)}
                log.write(json.dumps(trainer.last) + "\n")
                log.flush()
                if step_bar:
                    step_bar.set_postfix(loss=f"{terms['total']:.3f}", action=f"{terms['action']:.3f}")
            if step_bar:
                step_bar.update(1)
            if trainer.step % cfg.save_every == 0:
                trainer.save(run)
            if _out_of_time(cfg, start, ranks):
                break
    if step_bar:
        step_bar.close()
    trainer.save(run)
    return trainer
