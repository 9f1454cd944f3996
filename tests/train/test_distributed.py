"""linkvla-train under torchrun: 2 CPU ranks (gloo) at half the rows each give the weights 1 process gives
with the same batch, and a stopped 2-rank run resumes to the same weights."""

import json
import subprocess
import sys

import pytest
from safetensors.torch import load_file

RUN = ["--steps", "4", "--scenes", "16", "--hazards", "0", "--world-views", "0", "--batch", "8", "--threads", "1", "--no-progress"]
# Float tolerance after 4 AdamW steps: the shards sum the same terms in another order. Training each share on
# its own mean instead of the whole batch's count (the mistake this guards against) differs by about 1e-2.
ATOL = 1e-4


def _train(out, *extra, ranks=1):
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(ranks)] \
        if ranks > 1 else [sys.executable]
    done = subprocess.run([*launcher, "-m", "linkvla.apps.train", "-o", str(out), *RUN, *extra],
                          capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def _weights(run):
    return load_file(str(run / "checkpoint" / "model.safetensors"))


def _assert_close(a, b, atol=ATOL):
    assert set(a) == set(b)
    worst = max((a[k] - b[k]).abs().max().item() for k in a)
    assert worst <= atol, f"largest weight difference {worst:.2e} > {atol}"


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    run = tmp_path_factory.mktemp("ddp") / "one"
    _train(run)
    return run


def test_two_ranks_at_half_the_rows_give_the_weights_of_one(one_process, tmp_path):
    done = _train(tmp_path / "two", ranks=2)
    assert done.stdout.count("finished;") == 1  # rank 0 speaks for the job
    _assert_close(_weights(one_process), _weights(tmp_path / "two"))
    last = [json.loads((run / "loss.jsonl").read_text().splitlines()[-1]) for run in (one_process, tmp_path / "two")]
    for entry in last:
        entry.pop("elapsed_s")
    assert last[1] == pytest.approx(last[0], abs=1e-4)  # the logged terms are the whole batch's, not rank 0's share


def test_a_stopped_two_rank_run_resumes_to_the_same_weights(one_process, tmp_path):
    run = tmp_path / "resumed"
    first = _train(run, "--minutes", "0.00001", ranks=2)  # out of time after the first step, on both ranks
    assert "stopped at step 1 of 4" in first.stdout
    _train(run, "--resume", ranks=2)
    _assert_close(_weights(one_process), _weights(run))


def test_a_batch_that_does_not_split_over_the_ranks_is_refused(tmp_path):
    done = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                           "-m", "linkvla.apps.train", "-o", str(tmp_path / "odd"), "--steps", "1", "--scenes", "4",
                           "--hazards", "0", "--world-views", "0", "--batch", "3", "--no-progress"], capture_output=True, text=True, timeout=120)
    assert done.returncode != 0 and "--batch 3 must split evenly over the 2 ranks" in done.stderr


def test_the_motion_term_splits_over_the_ranks_as_the_others_do(tmp_path):
    """Its sum over the whole batch's count of speed tokens (train.motion): a share's own mean would differ."""
    _train(tmp_path / "one", "--motion", "1", "--p-understanding", "0.5")
    _train(tmp_path / "two", "--motion", "1", "--p-understanding", "0.5", ranks=2)
    _assert_close(_weights(tmp_path / "one"), _weights(tmp_path / "two"))
    last = [json.loads((tmp_path / run / "loss.jsonl").read_text().splitlines()[-1]) for run in ("one", "two")]
    assert last[0]["motion"] > 0 and last[1]["motion"] == pytest.approx(last[0]["motion"], abs=1e-4)
