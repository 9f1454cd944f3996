"""linkvla-train's recipe flags come from TrainConfig's fields: each flagged field is a flag, parsed back into the
field it came from, its default the config's."""

import argparse
import dataclasses

import pytest
from linkvla.train.flags import add_flags, flag, from_flags
from linkvla.train.loop import TrainConfig


def _parse(argv: list[str], defaults=None):
    defaults = defaults or TrainConfig()
    p = argparse.ArgumentParser()
    add_flags(p, defaults)
    return from_flags(p.parse_args(argv), defaults)


def test_no_flags_give_the_defaults_back():
    assert _parse([]) == TrainConfig()
    saved = dataclasses.replace(TrainConfig(), steps=77, loss=dataclasses.replace(TrainConfig().loss, soft_labels=False))
    assert _parse([], saved) == saved  # --resume: the saved run's recipe is the default


def test_each_flag_sets_its_own_field_nested_ones_included():
    d = TrainConfig()
    want = dataclasses.replace(
        d, steps=50, kernels="reference",
        loss=dataclasses.replace(d.loss, soft_labels=False, understanding_weight=0.7, grounding_weight=0.0),
        sequences=dataclasses.replace(d.sequences, redream_modes=("stop", "faster"), redream_roads="clear"))
    got = _parse(["--steps", "50", "--kernels", "reference", "--one-hot", "--lambda", "0.7", "--grounding", "0",
                  "--redream-modes", "stop", "faster", "--redream-roads", "clear"])
    assert got == want


def test_only_flagged_fields_are_flags_and_their_help_says_the_default():
    p = argparse.ArgumentParser()
    add_flags(p, TrainConfig())
    by_flag = {a.option_strings[0]: a for a in p._actions if a.option_strings and a.dest != "help"}
    assert "--warmup" not in by_flag and "--sigma" not in by_flag  # the recipe's fixed parts
    assert by_flag["--steps"].help == "optimiser steps (default 5000)"
    assert by_flag["--free-speed"].help.endswith("0 keeps the speed (default 0)")  # the {default:g} format spec
    assert by_flag["--one-hot"].default is False  # soft labels on: the negated flag is off


def test_a_value_the_config_refuses_is_a_value_error_and_a_choice_outside_its_list_a_usage_error():
    with pytest.raises(ValueError, match="lr > 0"):
        _parse(["--lr", "0"])
    with pytest.raises(SystemExit):
        _parse(["--kernels", "fastest"])


def test_a_field_of_another_config_becomes_a_flag_the_same_way():
    @dataclasses.dataclass(frozen=True)
    class Inner:
        keep: bool = dataclasses.field(default=True, metadata=flag("drop it", name="--drop", negate=True))

    @dataclasses.dataclass(frozen=True)
    class Outer:
        rate_hz: float = dataclasses.field(default=10.0, metadata=flag("rate (default {default:g} Hz)"))
        inner: Inner = dataclasses.field(default_factory=Inner)

    assert _parse(["--rate-hz", "5", "--drop"], Outer()) == Outer(rate_hz=5.0, inner=Inner(keep=False))
