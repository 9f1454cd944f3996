"""Training sequences: one scene -> the token sequence, positions, attention segments and targets.

Notation
    T   sequence length       P   prompt length (ending with the two goal tokens)
    n   n_path + n_speed = 30 waypoint tokens: path p_1..p_20, then speed s_1..s_10

Generation [V, L, A] (paper, section 3.3), C2F and AR sharing one prompt in one sequence, laid out by
linkvla.core.schedule (the segments, positions and targets below are its C2F block and AR chain):

    prompt ... [PG] [WG] | c_1 ... c_30                 | p_20 s_10 p_1 ... p_19 s_1 ... s_8
    segment:   prefix    | block (refinement, parallel) | ar (endpoint-first chain)
    position:  0 .. P-1  | P .. P+29                    | P .. P+28
    targets:   PG -> p_20, WG -> s_10 | c_i -> w_i (all 30)  | s_10 -> p_1, p_k -> p_k+1, p_19 -> s_1, s_k -> s_k+1

The coarse tokens c_i interpolate the ground-truth endpoints from the ego origin, as C2F decoding
interpolates the predicted ones; `coarse_jitter` moves an endpoint by one cell now and then so that the
refinement also learns to correct a slightly wrong endpoint. The block sees the prompt and itself; the
chain sees the prompt and its own past, never the block: both continue the prompt exactly as the
runtime's refine graph and decode steps do, at the same positions. With commentary (chain of thought),
the prompt's assistant turn holds the commentary before [PG] [WG] and the language targets supervise it,
ending with the prediction of [PG] (runtime.phases.plan_cot stops there).

Understanding [V, A, L]: the prompt carries the ground-truth trajectory's 30 tokens and asks for a
description; the caption (and <|im_end|>) are the language targets, and its 10 speed tokens carry the
motion labels of train.motion. With `p_redream`, the trajectory is now
and then the dreamer's under another family drawn afresh for the same scene (sim.scene.redream): the
caption then follows the trajectory alone, not the picture or the scene's own instruction.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import torch
from linkvla.core.codebook import ActionCodebook
from linkvla.core.prompt import Prompt, SpecialIds, build_prompt, encode_text
from linkvla.core.schedule import AR, ATTENDS, BLOCK, PAD, PREFIX, PlanSchedule
from linkvla.core.vocab import TokenLayout
from linkvla.sim.language import caption, commentary, instruction
from linkvla.sim.scene import DREAM_MODES, Scene, redream
from linkvla.sim.world_views import WorldView
from tokenizers import Tokenizer

from .flags import flag
from .motion import motion_labels

# The families an understanding sequence may caption on any scene's road (sim.scene.dream): the dream modes but
# objects, whose trajectory needs an object in the picture (and not none, whose caption names what it shows).
REDREAM_MODES = tuple(m for m in DREAM_MODES if m != "objects")
REDREAM_ROADS = ("all", "clear")


@dataclass(frozen=True)
class SequenceOptions:
    # the rest are [V, L, A]
    p_understanding: float = field(default=0.3, metadata=flag(
        "share of [V, A, L] understanding sequences (default {default})"))
    # commentary before the goal tokens
    p_commentary: float = field(default=0.5, metadata=flag(
        "share of generation sequences with commentary (default {default})"))
    coarse_jitter: float = 0.3  # probability, per endpoint, of a one-cell move before interpolation
    # A freshly drawn dreamer trajectory of redream_modes instead of the scene's own ground truth. 0 in the
    # default's recipe: in three full runs it lifted the captions' families by about 4 points and lowered the scene
    # reactions below 85 % (docs/model-card.md, "Why the speed families' captions miss").
    p_redream: float = field(default=0.0, metadata=flag(
        "share of understanding sequences that caption another family's trajectory on the scene's road (default "
        "{default}: the scenes' own; docs/training.md)"))
    # Each as likely. Lane change and stop are captioned right without redreaming; faster, slower and target speed
    # are the ones mistaken for one another.
    redream_modes: tuple[str, ...] = field(default=REDREAM_MODES, metadata=flag(
        "the families a redreamed caption is drawn from (default: all of them)", choices=REDREAM_MODES))
    # "clear": on those roads an understanding sequence's caption always says what the picture makes the plan do
    # (docs/model-card.md)
    redream_roads: str = field(default="all", metadata=flag(
        "the roads a caption is redreamed on: all, or clear ones (no stop line, no lead car; default {default})",
        choices=REDREAM_ROADS))

    def __post_init__(self) -> None:
        for name in ("p_understanding", "p_commentary", "coarse_jitter", "p_redream"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"SequenceOptions: {name} must be a probability in [0, 1], got {getattr(self, name)}")
        modes = tuple(self.redream_modes)  # a recipe read back from JSON holds a list
        if not modes or len(set(modes)) != len(modes) or not set(modes) <= set(REDREAM_MODES):
            raise ValueError(f"SequenceOptions: redream_modes must be distinct families of {REDREAM_MODES}, "
                             f"got {self.redream_modes!r}")
        object.__setattr__(self, "redream_modes", modes)
        if self.redream_roads not in REDREAM_ROADS:
            raise ValueError(f"SequenceOptions: redream_roads must be one of {REDREAM_ROADS}, got {self.redream_roads!r}")


@dataclass(frozen=True)
class Sequence:
    ids: np.ndarray  # (T,) vocabulary ids
    positions: np.ndarray  # (T,) rotary positions
    segments: np.ndarray  # (T,) PREFIX / BLOCK / AR
    action_at: np.ndarray  # (Na,) sequence indices whose output predicts an action token
    action_target: np.ndarray  # (Na,) codebook indices
    text_at: np.ndarray  # (Nt,) sequence indices whose output predicts a text (or goal) token
    text_target: np.ndarray  # (Nt,) vocabulary ids
    understanding: bool
    image_positions: np.ndarray  # (M,) where the image-context tokens sit
    motion_at: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (n_s,) the speed tokens (understanding)
    motion_target: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # (n_s,) train.motion.MOTIONS


@dataclass(frozen=True)
class Vocabulary:
    """What building a sequence needs of the model and its tokenizer."""

    tokenizer: Tokenizer
    layout: TokenLayout
    codebook: ActionCodebook
    schedule: PlanSchedule
    n_image_tokens: int

    @cached_property  # read for every understanding sequence and every batch
    def special(self) -> SpecialIds:
        return SpecialIds.from_tokenizer(self.tokenizer)

    @cached_property  # a batch tokenizes ~150 strings, from a few thousand distinct ones in the whole run
    def _encoded(self) -> dict[str, tuple[int, ...]]:
        return {}

    def text(self, s: str) -> tuple[int, ...]:
        ids = self._encoded.get(s)
        if ids is None:
            ids = self._encoded[s] = tuple(encode_text(self.tokenizer, s))
        return ids

    def prompt(self, scene: Scene | WorldView, *, instruction_text: str | None, goals: bool,
               trajectory: np.ndarray | None = None) -> Prompt:
        return build_prompt(self.tokenizer, self.layout, self.codebook, n_image_tokens=self.n_image_tokens,
                            speed=scene.speed, target=scene.targets, instruction=instruction_text, goals=goals,
                            trajectory=trajectory, encode=self.text)


def _jitter(codebook: ActionCodebook, index: int, rng: np.random.Generator) -> int:
    """Move a token one cell along a random grid axis (staying on the grid)."""
    nx, ny = codebook.shape
    bx, by = divmod(int(index), ny)
    if rng.random() < 0.5:
        bx = int(np.clip(bx + rng.choice((-1, 1)), 0, nx - 1))
    else:
        by = int(np.clip(by + rng.choice((-1, 1)), 0, ny - 1))
    return bx * ny + by


def generation_sequence(prompt_ids: np.ndarray, truth: np.ndarray, vocab: Vocabulary, image_positions: np.ndarray,
                        rng: np.random.Generator, options: SequenceOptions,
                        commentary_from: int | None = None) -> Sequence:
    """prompt_ids ending in [PG] [WG]; truth (30,) codebook indices, path then speed.

    commentary_from: index of the first commentary token in prompt_ids (None: no commentary).
    """
    lay, cb, sched = vocab.layout, vocab.codebook, vocab.schedule
    n, p = sched.n, len(prompt_ids)
    assert len(truth) == n, f"expected {n} ground-truth tokens, got {len(truth)}"
    assert prompt_ids[-2:].tolist() == [lay.path_goal, lay.waypoint_goal], "a generation prompt ends with [PG] [WG]"
    goals = truth[list(sched.goal_waypoints)]  # (2,) what the outputs at [PG] and [WG] predict
    ends = [int(g) for g in goals]
    for k in range(2):
        if rng.random() < options.coarse_jitter:
            ends[k] = _jitter(cb, ends[k], rng)
    coarse = sched.coarse(cb, np.array(ends))  # (n,)
    chain = truth[list(sched.ar_inputs)]  # (n - 1,)
    chain_target = truth[list(sched.ar_targets)]  # outputs of chain[1:], (n - 2,)
    ids = np.concatenate([prompt_ids, lay.action_ids(coarse), lay.action_ids(chain)])
    positions = np.concatenate([np.arange(p), sched.block_positions(p), sched.chain_positions(p)])
    segments = np.concatenate([np.full(p, PREFIX), np.full(n, BLOCK), np.full(len(chain), AR)])
    action_at = np.concatenate([[p - 2, p - 1], p + np.arange(n), p + n + 1 + np.arange(len(chain_target))])
    action_target = np.concatenate([goals, truth, chain_target])
    if commentary_from is None:
        text_at = text_target = np.zeros(0, np.int64)
    else:  # from the assistant-turn opener to the last commentary token; the last target is [PG]
        text_at = np.arange(commentary_from - 1, p - 2)
        text_target = prompt_ids[commentary_from : p - 1]
    return Sequence(ids=ids, positions=positions, segments=segments, action_at=action_at,
                    action_target=action_target, text_at=text_at, text_target=text_target,
                    understanding=False, image_positions=image_positions)


def understanding_sequence(prompt_ids: np.ndarray, caption_ids: list[int], vocab: Vocabulary,
                           image_positions: np.ndarray, motion: np.ndarray | None = None) -> Sequence:
    """prompt_ids of a trajectory-description prompt (open assistant turn) + caption + <|im_end|>.

    motion: (n_s,) train.motion labels of the trajectory's speed waypoints, set on its speed tokens: the last
    n_s action tokens of the prompt (the trajectory follows the route's target tokens)."""
    answer = np.array([*caption_ids, vocab.special.im_end], np.int64)
    ids = np.concatenate([prompt_ids, answer])
    p = len(prompt_ids)
    motion_at = motion_target = np.zeros(0, np.int64)
    if motion is not None:
        lay = vocab.layout
        actions = np.flatnonzero((prompt_ids >= lay.action_start) & (prompt_ids < lay.action_stop))
        n_s = vocab.schedule.n_speed
        if len(motion) != n_s or len(actions) < vocab.schedule.n:
            raise ValueError(f"understanding_sequence: expected {n_s} motion labels and a prompt with the trajectory's "
                             f"{vocab.schedule.n} action tokens, got {len(motion)} labels and {len(actions)} action tokens")
        motion_at, motion_target = actions[-n_s:], np.asarray(motion, np.int64)
    return Sequence(ids=ids, positions=np.arange(len(ids)), segments=np.full(len(ids), PREFIX),
                    action_at=np.zeros(0, np.int64), action_target=np.zeros(0, np.int64),
                    text_at=np.arange(p - 1, len(ids) - 1), text_target=answer, understanding=True,
                    image_positions=image_positions, motion_at=motion_at, motion_target=motion_target)


def make_sequence(scene: Scene | WorldView, vocab: Vocabulary, rng: np.random.Generator,
                  options: SequenceOptions) -> Sequence:
    """A random training sequence of one scene: understanding, or generation with or without commentary. A world
    view (sim/world_views.py) gives a generation sequence without commentary, under its instruction as the world
    said it: its caption and commentary would need a Scene's family and hazards."""
    truth_pts = scene.truth.points()
    enc = vocab.codebook.encode(truth_pts, report=True)
    if enc.n_clamped:
        raise ValueError(f"scene {scene.seed}: {enc.n_clamped} ground-truth waypoints lie off the action grid")
    if isinstance(scene, WorldView):
        prompt = vocab.prompt(scene, instruction_text=scene.instruction, goals=True)
        return generation_sequence(prompt.ids, enc.indices, vocab, prompt.image_positions, rng, options)
    if rng.random() < options.p_understanding:
        # No draw at 0: the batches of the default's recipe, and of runs from before the option, stay as they were
        # "clear" roads: the picture shows no stop line and no lead car, whether or not the expert brakes for them
        road_ok = options.redream_roads == "all" or (scene.stop_line is None and scene.lead is None)
        if options.p_redream and road_ok and rng.random() < options.p_redream:
            modes = options.redream_modes
            scene = redream(scene, modes[int(rng.integers(len(modes)))], rng)
            truth_pts = scene.truth.points()
        prompt = vocab.prompt(scene, instruction_text=None, goals=False, trajectory=truth_pts)
        return understanding_sequence(prompt.ids, vocab.text(caption(scene)), vocab, prompt.image_positions,
                                      motion_labels(scene.speed, scene.truth.speed))
    said = instruction(scene, rng)
    if rng.random() < options.p_commentary:
        prompt = vocab.prompt(scene, instruction_text=said, goals=False)
        words = vocab.text(commentary(scene))
        ids = np.concatenate([prompt.ids, words, [vocab.layout.path_goal, vocab.layout.waypoint_goal]]).astype(np.int64)
        return generation_sequence(ids, enc.indices, vocab, prompt.image_positions, rng, options,
                                   commentary_from=len(prompt.ids))
    prompt = vocab.prompt(scene, instruction_text=said, goals=True)
    return generation_sequence(prompt.ids, enc.indices, vocab, prompt.image_positions, rng, options)


# ---- batches -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Batch:
    ids: torch.Tensor  # (B, T)
    positions: torch.Tensor  # (B, T)
    segments: torch.Tensor  # (B, T), PAD after each sequence's end
    image_positions: torch.Tensor  # (M,), the same in every sequence
    action_at: torch.Tensor  # (Na, 2) [batch row, sequence index]
    action_target: torch.Tensor  # (Na,)
    text_at: torch.Tensor  # (Nt, 2)
    text_target: torch.Tensor  # (Nt,)
    text_understanding: torch.Tensor  # (Nt,) bool: the target belongs to an understanding sequence
    motion_at: torch.Tensor  # (Nm, 2) [batch row, sequence index] of the understanding sequences' speed tokens
    motion_target: torch.Tensor  # (Nm,) train.motion.MOTIONS


def collate(seqs: list[Sequence], pad_id: int) -> Batch:
    t = max(len(s.ids) for s in seqs)
    b = len(seqs)
    ids = np.full((b, t), pad_id, np.int64)
    positions = np.zeros((b, t), np.int64)
    segments = np.full((b, t), PAD, np.int64)
    for i, s in enumerate(seqs):
        ids[i, : len(s.ids)], positions[i, : len(s.ids)], segments[i, : len(s.ids)] = s.ids, s.positions, s.segments
        if not np.array_equal(s.image_positions, seqs[0].image_positions):
            raise ValueError("collate: every sequence of a batch must hold its image block at the same positions")

    def where(field: str) -> np.ndarray:
        return np.concatenate([np.stack([np.full(len(getattr(s, field)), i), getattr(s, field)], 1) for i, s in enumerate(seqs)])

    return Batch(
        ids=torch.from_numpy(ids), positions=torch.from_numpy(positions), segments=torch.from_numpy(segments),
        image_positions=torch.from_numpy(seqs[0].image_positions),
        action_at=torch.from_numpy(where("action_at").astype(np.int64)),
        action_target=torch.from_numpy(np.concatenate([s.action_target for s in seqs]).astype(np.int64)),
        text_at=torch.from_numpy(where("text_at").astype(np.int64)),
        text_target=torch.from_numpy(np.concatenate([s.text_target for s in seqs]).astype(np.int64)),
        text_understanding=torch.from_numpy(np.concatenate([np.full(len(s.text_target), s.understanding) for s in seqs])),
        motion_at=torch.from_numpy(where("motion_at").astype(np.int64)),
        motion_target=torch.from_numpy(np.concatenate([s.motion_target for s in seqs]).astype(np.int64)),
    )


def sequence_mask(segments: torch.Tensor) -> torch.Tensor:
    """segments (B, T) -> attention mask (B, 1, T, T) bool, query x key, by the schedule's ATTENDS.

    prefix: causal over the prefix; block: the prefix and the whole block; ar: the prefix and the chain's
    past; padding sees and is seen by nothing (its rows are never read).
    """
    t = segments.shape[1]
    q, k = segments[:, :, None], segments[:, None, :]  # (B, T, 1), (B, 1, T)
    causal = torch.ones(t, t, dtype=torch.bool, device=segments.device).tril()[None]  # (1, T, T)
    m = torch.zeros(segments.shape[0], t, t, dtype=torch.bool, device=segments.device)  # (B, T, T)
    for q_seg, rules in ATTENDS.items():
        for k_seg, kind in rules:
            m |= (q == q_seg) & (k == k_seg) & (causal if kind == "causal" else True)
    return m[:, None]
