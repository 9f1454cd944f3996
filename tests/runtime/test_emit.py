"""plan_and_emit: the frame planned as Engine.plan plans it, handed to each sink in order; a refusal goes to the
refused sink alone, without a plan."""

import numpy as np
import pytest
from linkvla.runtime import Engine, InputError
from linkvla.runtime.bundle_cache import default_bundle
from linkvla.runtime.emit import plan_and_emit
from linkvla.sim.render import road_frame

INPUTS = {"speed": 5.0, "target": (30.0, 0.0), "command": None, "instruction": "change to the left lane"}


@pytest.fixture(scope="module")
def engine():
    return Engine.load(default_bundle())


def test_the_record_is_the_callers_fields_then_the_plan_and_the_sinks_see_it_in_order(engine):
    frame = road_frame(0.002)
    seen = []
    out = plan_and_emit(engine, frame, INPUTS, plan="c2f", cot=False, stamp_ns=7,
                        fields=lambda plan: {"frame": 3, "planned": plan is not None},
                        sinks=[lambda o: seen.append(("first", o)), lambda o: seen.append(("second", o))],
                        refused=lambda o: seen.append(("refused", o)))
    want = engine.plan(frame, speed=5.0, target=(30.0, 0.0), instruction="change to the left lane", plan="c2f")
    assert [name for name, _ in seen] == ["first", "second"] and all(o is out for _, o in seen)
    assert list(out.record)[:2] == ["frame", "planned"] and out.record["planned"] is True
    assert out.record["tokens"] == want.to_dict()["tokens"] and out.error is None
    np.testing.assert_array_equal(out.plan.path, want.path)
    assert out.stamp_ns == 7 and out.image is frame


def test_a_command_counts_only_without_a_target(engine):
    both = dict(INPUTS, command="turn left")
    out = plan_and_emit(engine, road_frame(0.0), both, plan="c2f", cot=False, stamp_ns=0, fields=lambda p: {},
                        sinks=[], refused=lambda o: None)
    assert out.plan is not None  # the target was planned with; Engine.plan would refuse both at once


@pytest.mark.parametrize("image, inputs, says", [
    (InputError("frame.png: not an image"), INPUTS, "not an image"),
    (road_frame(0.0), dict(INPUTS, target=(1e9, 0.0)), "outside the action grid"),
])
def test_a_refused_frame_goes_to_the_refused_sink_alone_without_a_plan_and_with_the_reason(engine, image, inputs,
                                                                                           says):
    seen, planned = [], []
    out = plan_and_emit(engine, image, inputs, plan="c2f", cot=False, stamp_ns=0,
                        fields=lambda plan: {"planned": plan is not None}, sinks=[planned.append], refused=seen.append)
    assert seen == [out] and planned == [] and out.plan is None and says in out.error
    assert out.record == {"planned": False, "valid": False, "error": out.error}
