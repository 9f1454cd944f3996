"""linkvla-train's recipe flags, generated from TrainConfig's fields: a knob is written once, as a field whose
metadata says what it does, and becomes a flag, its help and its default from there.

    steps: int = field(default=5000, metadata=flag("optimiser steps (default {default})"))

gives `--steps N` with that help. A field without flag metadata is no flag (the recipe's fixed parts). Nested
config dataclasses (TrainConfig.loss, .sequences) are walked too; their flags are named by the field alone.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from collections.abc import Iterator


def flag(help: str, *, name: str | None = None, choices: tuple[str, ...] | None = None, negate: bool = False) -> dict:
    """Field metadata that makes the field a flag. help: its text, `{default}` (with an optional format spec)
    standing for the current default; name: the flag where it is not --field-name; choices: the values it takes;
    negate: a bool field whose flag turns it off (--one-hot for soft_labels)."""
    return {"flag": {"help": help, "name": name, "choices": choices, "negate": negate}}


def _fields(config, path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], dataclasses.Field, type]]:
    """(path, field, resolved type) of every field of `config` and of the config dataclasses inside it."""
    hints = typing.get_type_hints(type(config))
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            yield from _fields(value, (*path, f.name))
        elif "flag" in f.metadata:
            yield (*path, f.name), f, hints[f.name]


def _dest(path: tuple[str, ...]) -> str:
    return "__".join(path)


def _get(config, path: tuple[str, ...]):
    for name in path:
        config = getattr(config, name)
    return config


def add_flags(parser: argparse.ArgumentParser, defaults) -> None:
    """A flag per flagged field of `defaults` (a config dataclass instance), its default the instance's value."""
    for path, f, kind in _fields(defaults):
        spec, value = f.metadata["flag"], _get(defaults, path)
        name = spec["name"] or "--" + path[-1].replace("_", "-")
        shown = (not value) if spec["negate"] else value
        help_text = spec["help"].format(default=shown)
        metavar = None if spec["choices"] else name.lstrip("-").upper().replace("-", "_")  # the flag's, not the dest's
        if kind is bool:
            parser.add_argument(name, dest=_dest(path), action="store_true", default=shown, help=help_text)
        elif typing.get_origin(kind) is tuple:
            parser.add_argument(name, dest=_dest(path), nargs="+", choices=spec["choices"], default=list(value),
                                metavar=metavar, help=help_text)
        else:
            parser.add_argument(name, dest=_dest(path), type=kind, choices=spec["choices"], default=value,
                                metavar=metavar, help=help_text)


def from_flags(args: argparse.Namespace, defaults):
    """`defaults` with every flagged field set from what add_flags parsed (validated by the dataclasses)."""
    return _replaced(defaults, args, ())


def _replaced(config, args: argparse.Namespace, path: tuple[str, ...]):
    changes = {}
    for f in dataclasses.fields(config):
        here, value = (*path, f.name), getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            changes[f.name] = _replaced(value, args, here)
        elif "flag" in f.metadata:
            given = getattr(args, _dest(here))
            given = (not given) if f.metadata["flag"]["negate"] else given
            changes[f.name] = tuple(given) if isinstance(value, tuple) else given
    return dataclasses.replace(config, **changes)
