"""A recorded step of the shooting core (kust.shooting.Step) carries every field of the ShootingStep
message under the message's names (phase, parameter, iteration, residual_norm, residual_max,
step_length, unknowns), so a shooting node publishes it without a mapping table."""

import dataclasses

import messages as m
from kust.shooting import Step


def test_every_shooting_step_field_is_a_step_attribute():
    own = {f.name for f in dataclasses.fields(m.ShootingStep)} - {"header", "task_id"}
    s = Step("continuation", 0.25, 3, 1.5e-3, 1e-3, 0.5, (0.1, -0.2, float("inf")))
    assert own == {"phase", "parameter", "iteration", "residual_norm", "residual_max", "step_length", "unknowns"}
    seq = m.Sequencer("r1", "shooter-1")
    msg = m.ShootingStep(header=seq.header(), task_id="shoot-1", **{k: getattr(s, k) for k in own})
    assert m.decode(m.encode(msg), expected=m.ShootingStep) == msg
