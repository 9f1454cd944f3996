"""Fixtures of the training tests."""

import pytest
from linkvla.train.sequences import Vocabulary


@pytest.fixture(scope="module")
def vocab(tiny_model, tiny_tokenizer):
    """What building a training sequence needs, for the session's tiny model and tokenizer."""
    cfg = tiny_model.cfg
    return Vocabulary(tokenizer=tiny_tokenizer, layout=tiny_model.layout, codebook=tiny_model.codebook,
                      schedule=tiny_model.schedule, n_image_tokens=cfg.tiles_per_frame * cfg.tokens_per_tile)
