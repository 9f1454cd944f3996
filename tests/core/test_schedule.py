"""The plan schedule by hand, and the three places that follow it: the torch reference (export/generate.py),
the runtime's phases (runtime/phases.py) and the training sequences (train/sequences.py). Each one's
positions, fed tokens and attention are derived here from the schedule and compared."""

import numpy as np
import pytest
import torch
from linkvla.core.codebook import ActionCodebook, coarse_trajectory
from linkvla.core.contract import COARSE_TOKENS, DECODER, INPUT_IDS, POSITION_IDS, PREFILL, REFINE
from linkvla.core.prompt import Prompt, PromptTemplate
from linkvla.core.schedule import AR, AR_CHUNK, BLOCK, PAD, PREFIX, PlanSchedule, segment_mask
from linkvla.core.shipped import TINY_TOKENIZER
from linkvla.export import generate_ar, generate_c2f
from linkvla.export.bundle import golden_inputs, load_golden
from linkvla.export.qwen2_decoder import block_mask, causal_mask
from linkvla.runtime.bundle import Bundle
from linkvla.runtime.phases import Phases
from linkvla.train.sequences import SequenceOptions, Vocabulary, generation_sequence, sequence_mask

SMALL = PlanSchedule(n_path=3, n_speed=2)  # waypoints p1 p2 p3 s1 s2 = 0 1 2 3 4


def test_the_small_schedule_by_hand():
    assert SMALL.n == 5 and SMALL.goal_waypoints == (2, 4)
    assert SMALL.ar_targets == (0, 1, 3)  # p1, p2, s1 (p3 and s2 are the endpoints)
    assert SMALL.ar_inputs == (2, 4, 0, 1)  # p3 s2 p1 p2: s1 is generated last and never fed
    assert SMALL.block_positions(7).tolist() == [7, 8, 9, 10, 11]
    assert SMALL.chain_positions(7).tolist() == [7, 8, 9, 10]
    assert SMALL.assemble(np.array([92, 94]), [90, 91, 93]).tolist() == [90, 91, 92, 93, 94]
    with pytest.raises(ValueError, match="expected 3 generated"):
        SMALL.assemble(np.array([1, 2]), [1, 2])


def test_the_paper_schedule():
    s = PlanSchedule()
    assert (s.n_path, s.n_speed, s.n, s.goal_waypoints) == (20, 10, 30, (19, 29))
    assert len(s.ar_inputs) == 29 and len(s.ar_targets) == 28 and set(s.ar_targets) | set(s.goal_waypoints) == set(range(30))
    assert (s.path_spacing_m, s.speed_interval_s) == (1.0, 0.25)


def test_coarse_interpolates_each_trajectory_from_the_ego_origin():
    cb = ActionCodebook()
    ends = cb.encode(np.array([[20.0, 4.0], [12.0, 1.0]]))
    got = PlanSchedule().coarse(cb, ends)
    e_path, e_speed = cb.decode(ends)
    want = cb.encode(np.concatenate([coarse_trajectory(e_path, 20), coarse_trajectory(e_speed, 10)]))
    assert np.array_equal(got, want) and got[19] == ends[0] and got[29] == ends[1]


def test_the_plan_section_round_trips_and_rejects_other_fields():
    assert PlanSchedule.from_dict(SMALL.to_dict()) == SMALL
    with pytest.raises(ValueError, match="re-export"):
        PlanSchedule.from_dict({"n_path": 20, "n_speed": 10})
    with pytest.raises(ValueError, match="re-export"):
        PlanSchedule.from_dict({**PlanSchedule().to_dict(), "extra": 1})
    with pytest.raises(ValueError, match=">= 2"):
        PlanSchedule(n_path=1)


def test_segment_mask_by_hand():
    seg = np.array([PREFIX, PREFIX, BLOCK, BLOCK, AR, AR, PAD])
    want = np.array([[1, 0, 0, 0, 0, 0, 0], [1, 1, 0, 0, 0, 0, 0],
                     [1, 1, 1, 1, 0, 0, 0], [1, 1, 1, 1, 0, 0, 0],
                     [1, 1, 0, 0, 1, 0, 0], [1, 1, 0, 0, 1, 1, 0],
                     [0, 0, 0, 0, 0, 0, 0]], bool)
    assert np.array_equal(segment_mask(seg), want)


# ---- the three consumers -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def vocab(tiny_model, tiny_tokenizer):
    cfg = tiny_model.cfg
    return Vocabulary(tokenizer=tiny_tokenizer, layout=tiny_model.layout, codebook=tiny_model.codebook,
                      schedule=tiny_model.schedule, n_image_tokens=cfg.tiles_per_frame * cfg.tokens_per_tile)


def test_training_sequences_lay_out_the_schedule(vocab):
    s, lay = vocab.schedule, vocab.layout
    truth = np.arange(200, 200 + s.n)
    prompt = np.array([3, 4, lay.path_goal, lay.waypoint_goal])
    p = len(prompt)
    seq = generation_sequence(prompt, truth, vocab, np.zeros(0, np.int64), np.random.default_rng(0),
                              SequenceOptions(coarse_jitter=0.0))
    block, chain = slice(p, p + s.n), slice(p + s.n, None)
    assert np.array_equal(seq.positions[block], s.block_positions(p))
    assert np.array_equal(seq.positions[chain], s.chain_positions(p))
    assert np.array_equal(seq.ids[block], lay.action_ids(s.coarse(vocab.codebook, truth[list(s.goal_waypoints)])))
    assert np.array_equal(seq.ids[chain], lay.action_ids(truth[list(s.ar_inputs)]))
    # the targets: goals at [PG] [WG], every waypoint in the block, the chain's outputs after its first input
    at = dict(zip(seq.action_at.tolist(), seq.action_target.tolist(), strict=True))
    assert [at[p - 2], at[p - 1]] == truth[list(s.goal_waypoints)].tolist()
    assert [at[i] for i in range(p, p + s.n)] == truth.tolist()
    assert [at[p + s.n + 1 + k] for k in range(len(s.ar_targets))] == truth[list(s.ar_targets)].tolist()
    # the attention: the schedule's segment mask, which is what prefill + refine and prefill + the chain see
    mask = sequence_mask(torch.from_numpy(seq.segments)[None])[0, 0].numpy()
    assert np.array_equal(mask, segment_mask(seq.segments))
    assert np.array_equal(mask[block][:, : p + s.n], block_mask(s.n, p)[0, 0].numpy())
    chain_keys = np.r_[0:p, p + s.n : len(seq.ids)]
    assert np.array_equal(mask[chain][:, chain_keys], causal_mask(len(s.ar_inputs), p)[0, 0].numpy())
    assert not mask[chain][:, block].any()


def _prompt_and_pixels(case) -> tuple[Prompt, np.ndarray]:
    return Prompt(ids=case["input_ids"], image_positions=case["image_positions"]), case["pixel_values"]


def test_the_torch_reference_runs_the_schedule(tiny_model, monkeypatch):
    m, s = tiny_model, tiny_model.schedule
    (case,) = golden_inputs(m, TINY_TOKENIZER, PromptTemplate(), n=1)
    prompt, pixels = _prompt_and_pixels(case)
    p = len(prompt.ids)
    calls = []
    run = type(m).run
    monkeypatch.setattr(type(m), "run", lambda self, embeds, start, past, block=False: (
        calls.append((start, embeds.shape[1], block)), run(self, embeds, start, past, block))[1])
    generate_c2f(m, torch.from_numpy(pixels), prompt)
    assert calls == [(0, p, False), (int(s.block_positions(p)[0]), s.n, True)]
    calls.clear()
    plan = generate_ar(m, torch.from_numpy(pixels), prompt)
    chain = s.chain_positions(p)
    assert calls == [(0, p, False), (int(chain[0]), AR_CHUNK, False)] + [(int(c), 1, False) for c in chain[AR_CHUNK:]]
    assert np.array_equal(plan.tokens[list(s.goal_waypoints)], plan.endpoints)


@pytest.mark.parametrize("decoder", ["unified", "split"])
def test_the_runtime_phases_run_the_schedule(bundles, monkeypatch, decoder):
    bundle = Bundle.open(bundles["float32"])
    phases, s, lay = Phases(bundle, decoder=decoder), bundle.schedule, bundle.layout
    case = load_golden(bundle.path / bundle.manifest["golden"])[0]
    p = len(case["input_ids"])
    fed = []  # (graph, positions, vocabulary ids) of every decoder call
    run = Phases._run

    def spy(self, graph, feeds, past, release=False):
        ids = feeds[INPUT_IDS] if INPUT_IDS in feeds else lay.action_ids(feeds[COARSE_TOKENS])
        fed.append((graph, feeds[POSITION_IDS][0].tolist(), ids[0].tolist()))
        return run(self, graph, feeds, past, release)

    monkeypatch.setattr(Phases, "_run", spy)
    c2f = phases.plan_c2f(case["pixel_values"], case["input_ids"], case["image_positions"])
    refine_graph = DECODER if decoder == "unified" else REFINE
    coarse_ids = lay.action_ids(s.coarse(bundle.codebook, c2f.endpoints)).tolist()
    assert fed[1] == (refine_graph, s.block_positions(p).tolist(), coarse_ids)
    fed.clear()
    ar = phases.plan_ar(case["pixel_values"], case["input_ids"], case["image_positions"])
    chain = s.chain_positions(p).tolist()
    assert fed[1] == (DECODER if decoder == "unified" else PREFILL, chain[:AR_CHUNK], lay.action_ids(ar.endpoints).tolist())
    assert [f[1][0] for f in fed[2:]] == chain[AR_CHUNK:]
    # teacher forcing the runtime's own plan through the schedule feeds exactly what greedy decoding fed
    fed_ids = [i for f in fed[1:] for i in f[2]]
    assert fed_ids == lay.action_ids(ar.tokens[list(s.ar_inputs)]).tolist()
    # and the torch reference planned the same tokens on this case (golden outputs)
    assert np.array_equal(c2f.tokens, case["c2f_tokens"]) and np.array_equal(ar.tokens, case["ar_tokens"])
