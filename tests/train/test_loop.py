"""The training loop: a short run lowers the loss, a resumed run equals an uninterrupted one, the CLI
writes a checkpoint linkvla-export reads."""

import json

import pytest
import torch
from linkvla.apps.train import main
from linkvla.core.shipped import TINY_TOKENIZER
from linkvla.export.checkpoint import load_checkpoint
from linkvla.train.loop import TrainConfig, Trainer, learning_rate, train
from linkvla.train.objectives import LossConfig
from linkvla.train.sequences import SequenceOptions

# hazards=0, world_views=0: the loop's behaviour, not the default recipe's 4,000 hazard scenes and 4,000 world views
# (minutes to find, drive and draw)
SMALL = TrainConfig(scenes=12, hazards=0, world_views=0, steps=40, batch=4, warmup=5, lr=5e-3, log_every=1, save_every=1000)


def _log(run):
    return [json.loads(line) for line in (run / "loss.jsonl").read_text().splitlines()]


def test_a_short_run_lowers_the_loss(tmp_path):
    train(SMALL, tmp_path / "run", TINY_TOKENIZER)
    log = _log(tmp_path / "run")
    assert [r["step"] for r in log] == list(range(1, 41))
    first, last = log[:5], log[-5:]
    # measured: total falls to 0.62 of its start, the action term (slower: 5,656-way soft labels) to 0.76
    for term, bound in (("total", 0.75), ("action", 0.9)):
        assert sum(r[term] for r in last) < bound * sum(r[term] for r in first), term
    meta = json.loads((tmp_path / "run" / "checkpoint" / "linkvla.json").read_text())
    assert meta["training"]["step"] == 40 and meta["training"]["config"]["scenes"] == 12


def test_resume_equals_an_uninterrupted_run(tmp_path):
    cfg = TrainConfig(scenes=6, hazards=0, world_views=0, steps=5, batch=3, warmup=2, log_every=1, save_every=1000,
                      loss=LossConfig(motion_weight=1.0))
    straight = train(cfg, tmp_path / "straight", TINY_TOKENIZER)
    half = TrainConfig(**{**cfg.__dict__, "time_limit_s": 1e-9})  # stops after each first step; not part of the recipe
    stopped = train(half, tmp_path / "resumed", TINY_TOKENIZER)
    assert stopped.step == 1
    with pytest.raises(ValueError, match="different configuration"):
        train(TrainConfig(**{**half.__dict__, "lr": 1e-3}), tmp_path / "resumed", TINY_TOKENIZER, resume=True)
    resumed = train(half, tmp_path / "resumed", TINY_TOKENIZER, resume=True)
    assert resumed.step == 2
    while resumed.step < cfg.steps:
        resumed = train(half, tmp_path / "resumed", TINY_TOKENIZER, resume=True)
    for (name, a), b in zip(straight.model.state_dict().items(), resumed.model.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5, msg=name)
    for (name, a), b in zip(straight.grounding.state_dict().items(), resumed.grounding.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5, msg=f"grounding.{name}")
    for (name, a), b in zip(straight.motion.state_dict().items(), resumed.motion.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5, msg=f"motion.{name}")
    with pytest.raises(FileExistsError, match="--resume"):
        train(cfg, tmp_path / "straight", TINY_TOKENIZER)


def test_cli_resume_continues_with_the_runs_own_settings(tmp_path, capsys, monkeypatch):
    """`--resume` alone continues a run started with flags; a flag that would train other weights is refused,
    naming the field, before minutes go into drawing the scene pool."""
    run = ["-o", str(tmp_path / "r"), "--no-progress"]
    assert main([*run, "--steps", "2", "--scenes", "4", "--hazards", "0", "--world-views", "0", "--batch", "2", "--p-redream", "0.5",
                 "--world-dreams", "0.5", "--world-drive-offs", "0.25", "--minutes", "1e-9"]) == 0
    assert "stopped at step 1 of 2" in capsys.readouterr().out

    def no_pool(*args, **kwargs):
        raise AssertionError("the scene pool was drawn for a run that cannot resume")

    with monkeypatch.context() as m:
        m.setattr(Trainer, "create", no_pool)
        assert main([*run, "--resume", "--lr", "1e-3"]) == 1
    assert "lr (saved 0.002, given 0.001)" in capsys.readouterr().err
    assert main([*run, "--resume"]) == 0
    assert "finished" in capsys.readouterr().out
    training = json.loads((tmp_path / "r" / "checkpoint" / "linkvla.json").read_text())["training"]
    config = training["config"]
    assert training["step"] == 2 and config["scenes"] == 4 and config["batch"] == 2
    assert config["sequences"]["p_redream"] == 0.5 and config["world_dreams"] == 0.5 and config["world_drive_offs"] == 0.25
    made = json.loads((tmp_path / "r" / "train.json").read_text())  # what made it: the pool as drawn, code, CPU
    assert made["pool"] == 4 and made["world_drive_offs"] == 0.25 and made["cpu"]["model"] and made["revision"]


def test_a_resumed_run_logs_each_step_once(tmp_path):
    """A run killed after logging steps it had not saved trains them again on --resume; the log keeps the
    resumed run's lines for them, not the dead process's."""
    cfg = TrainConfig(scenes=6, hazards=0, world_views=0, steps=3, batch=3, warmup=1, log_every=1, save_every=1000)
    run = tmp_path / "run"
    train(TrainConfig(**{**cfg.__dict__, "time_limit_s": 1e-9}), run, TINY_TOKENIZER)  # saved at step 1
    with open(run / "loss.jsonl", "a") as log:  # what a process killed at step 2, before saving it, had logged
        log.write(json.dumps({"step": 2, "total": -1.0}) + "\n")
    train(cfg, run, TINY_TOKENIZER, resume=True)
    log = _log(run)
    assert [r["step"] for r in log] == [1, 2, 3] and all(r["total"] > 0 for r in log)


def test_learning_rate_warms_up_then_decays_to_a_tenth():
    cfg = TrainConfig(steps=100, warmup=10, lr=1.0)
    assert learning_rate(cfg, 0) == pytest.approx(0.1) and learning_rate(cfg, 9) == pytest.approx(1.0)
    assert learning_rate(cfg, 100) == pytest.approx(0.1)
    lrs = [learning_rate(cfg, s) for s in range(10, 101)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:], strict=False))


def test_cli_writes_a_loadable_checkpoint(tmp_path, capsys):
    assert main(["-o", str(tmp_path / "r"), "--steps", "3", "--scenes", "4", "--hazards", "1", "--world-views", "0", "--batch", "2",
                 "--no-progress", "--one-hot"]) == 0
    assert "finished; checkpoint:" in capsys.readouterr().out
    model = load_checkpoint(tmp_path / "r" / "checkpoint")
    assert model.cfg.name == "tiny"
    training = json.loads((tmp_path / "r" / "checkpoint" / "linkvla.json").read_text())["training"]
    assert training["config"]["hazards"] == 1 and "and 1 per scene-reaction hazard from seed 500000" in training["summary"]
    assert "grounding" in _log(tmp_path / "r")[-1] and training["config"]["loss"]["grounding_weight"] == 1.0
    assert main(["-o", str(tmp_path / "g0"), "--steps", "2", "--scenes", "4", "--hazards", "0", "--world-views", "0", "--batch", "2",
                 "--no-progress", "--grounding", "0"]) == 0
    assert "grounding" not in _log(tmp_path / "g0")[-1]
    assert main(["-o", str(tmp_path / "m"), "--steps", "2", "--scenes", "4", "--hazards", "0", "--world-views", "0", "--batch", "2",
                 "--no-progress", "--motion", "0.5"]) == 0
    assert "motion" in _log(tmp_path / "m")[-1]
    assert json.loads((tmp_path / "m" / "checkpoint" / "linkvla.json").read_text())["training"]["config"]["loss"][
        "motion_weight"] == 0.5
    assert main(["-o", str(tmp_path / "bad"), "--steps", "2", "--grounding", "-1", "--no-progress"]) == 2
    assert main(["-o", str(tmp_path / "r"), "--steps", "3", "--scenes", "4", "--hazards", "0", "--world-views", "0", "--no-progress"]) == 1  # exists, no --resume
    assert main(["-o", str(tmp_path / "q"), "--steps", "0", "--no-progress"]) == 2


def test_kernels_are_part_of_the_recipe():
    """Runs saved before the fused kernels trained with autograd's written-out forms: they resume with them."""
    old = {k: v for k, v in TrainConfig().to_dict().items() if k != "kernels"}
    assert TrainConfig.from_dict(old).kernels == "reference" and TrainConfig().kernels == "fused"
    assert TrainConfig(kernels="reference").recipe() != TrainConfig().recipe()  # they decide the bits
    with pytest.raises(ValueError, match="kernels must be one of"):
        TrainConfig(kernels="fast")


def test_the_committed_default_is_the_default_recipe():
    """Its recipe, as linkvla.json records it, is what `linkvla-train -o runs/default` trains, as the model card
    says: a changed default in TrainConfig (or a default trained with flags) would make the card's command
    train something else."""
    from linkvla.core.shipped import DEFAULT_MODEL_DIR

    recipe = json.loads((DEFAULT_MODEL_DIR / "linkvla.json").read_text())["training"]["config"]
    assert TrainConfig.from_dict(recipe).recipe() == TrainConfig().recipe()


def test_fused_and_reference_kernels_train_alike():
    """The same function two ways: a few steps from the same start end within float rounding of each other."""
    cfg = TrainConfig(scenes=6, hazards=0, world_views=0, steps=3, batch=4, warmup=1, log_every=1, save_every=1000)
    runs = {}
    for kernels in ("fused", "reference"):
        trainer = Trainer.create(TrainConfig(**{**cfg.__dict__, "kernels": kernels}), TINY_TOKENIZER)
        losses = [trainer.train_step()["total"] for _ in range(cfg.steps)]
        runs[kernels] = losses, trainer.model.state_dict()
    (fused, fused_w), (ref, ref_w) = runs["fused"], runs["reference"]
    assert fused == pytest.approx(ref, rel=1e-5)
    # AdamW's step is about lr (2e-3 here) whatever the gradient's size, so where a gradient is near 0 its
    # rounding shows; measured at most 2e-5 after 3 steps, while a wrong gradient moves weights by lr
    for name, w in fused_w.items():
        torch.testing.assert_close(w, ref_w[name], atol=1e-4, rtol=0, msg=name)


def test_redream_modes_are_part_of_the_recipe():
    """A run's saved recipe (JSON: a list) resumes as the recipe it was started with."""
    cfg = TrainConfig(sequences=SequenceOptions(p_redream=0.5, redream_modes=("faster", "slower")))
    back = TrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert back.recipe() == cfg.recipe() and back.recipe() != TrainConfig().recipe()
