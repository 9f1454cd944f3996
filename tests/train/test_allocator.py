"""train.allocator: with glibc keeping freed memory, a training step stops paying page faults for the large
tensors the step before freed. Each case runs in its own process: the setting is the process's for good."""

import json
import subprocess
import sys

import pytest

STEPS = """
import json, resource, sys
import torch
from linkvla.core.shipped import TINY_TOKENIZER
from linkvla.train.allocator import keep_freed_memory
from linkvla.train.loop import TrainConfig, Trainer

why = keep_freed_memory() if sys.argv[1] == "keep" else "not asked"
torch.set_num_threads(1)
trainer = Trainer.create(TrainConfig(scenes=8, hazards=0, world_views=0, batch=32, steps=10), TINY_TOKENIZER)
for _ in range(2):  # the first steps fault in whatever they touch, in either case
    trainer.train_step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(3):
    trainer.train_step()
print(json.dumps({"why": why, "faults": (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 3}))
"""


def _faults_per_step(mode: str) -> dict:
    done = subprocess.run([sys.executable, "-c", STEPS, mode], capture_output=True, text=True, timeout=300, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="a setting of glibc's allocator")
def test_kept_memory_spares_a_step_its_page_faults():
    kept, plain = _faults_per_step("keep"), _faults_per_step("plain")
    assert kept["why"] is None, kept["why"]
    # measured: 38,000-53,000 faults a step without, 1,700-3,100 with (batch 32; what is left is Python's, the
    # sequences', the tokenizer's)
    assert kept["faults"] < 0.25 * plain["faults"], (kept, plain)
