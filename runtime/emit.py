"""Plan a frame and emit it: the one path `linkvla-run`'s frame loop (apps/run.py) and the service's worker
(bridge/service.py) share.

plan_and_emit plans one frame with the inputs in force and hands an Emitted to each sink in order. A sink is
one output: a JSON line, an overlay picture, a recording, a zenoh key, a ROS topic, CAN. A frame whose inputs
or pixels the runtime refuses goes to the caller's `refused` sink alone, with no plan and the reason in its
record: the JSON lines say it, the service counts it and publishes nothing. A sink may add to the record for
the sinks after it (the replay's comparison with the recorded plan does).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from linkvla.core.prompt import PromptError

from .engine import Engine, Plan
from .preprocess import InputError


@dataclass(frozen=True)
class Emitted:
    """One frame as its sinks see it."""

    record: dict  # the caller's fields, then the plan's (Plan.to_dict); refused: valid False and the error
    plan: Plan | None  # None when the frame or its inputs were refused (only the refused sink sees that)
    image: np.ndarray | None  # the BGR frame planned on; None when it could not be read
    inputs: dict  # speed, target, command, instruction as planned with
    stamp_ns: int  # the frame's time
    encoded: bytes | None = None  # the frame as it arrived, where it came encoded (JPEG, PNG)

    @property
    def error(self) -> str | None:
        return self.record.get("error")


Sink = Callable[[Emitted], None]


def plan_and_emit(engine: Engine, image: np.ndarray | Exception, inputs: dict, *, plan: str, cot: bool,
                  fields: Callable[[Plan | None], dict], sinks: Sequence[Sink], refused: Sink, stamp_ns: int,
                  encoded: bytes | None = None) -> Emitted:
    """Plan `image` with `inputs` (a command counts only where no target is given) and emit it to `sinks`, or,
    where the runtime refuses the frame or its inputs, to `refused`.
    image: the frame, or the InputError its source raised reading it. fields(plan): the record's leading fields,
    asked for once the plan is made (a latency, a stamp), with the plan or None where it was refused."""
    try:
        if isinstance(image, Exception):
            raise image
        made = engine.plan(image, speed=inputs["speed"], target=inputs["target"],
                           command=inputs["command"] if inputs["target"] is None else None,
                           instruction=inputs["instruction"], plan=plan, cot=cot)
    except (InputError, PromptError) as e:
        record = {**fields(None), "valid": False, "error": str(e)}
        made = None
    else:
        record = {**fields(made), **made.to_dict()}
    out = Emitted(record, made, None if isinstance(image, Exception) else image, inputs, stamp_ns, encoded)
    for sink in (sinks if made is not None else [refused]):
        sink(out)
    return out
