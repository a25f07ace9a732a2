"""Random and malformed CAN frames: no crash, and no valve opened by garbage."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings as hsettings, strategies as st

from daemon.lockstep import run_lockstep
from daemon.loop import Controller, HoldStill
from daemon.operator.script import Move, ScriptedOperator
from daemon.shared.settings import load_file
from drivers.frames import Frame
from drivers.machine import codec_for
from drivers.readings import ValveState

KNOWN_IDS = [0x000, 0x191, 0x192, 0x193, 0x194, 0x711, 0x712, 0x713, 0x714]
KNOWN_EXT = [0x0CF029E2, 0x09F8011C, 0x09F1121C, 0x0DF8051C, 0x04FF10E0, 0x0CFE1190, 0x0CFE1290, 0x0CF0E480, 0x0CFE3180]

frames = st.one_of(
    st.builds(lambda i, d: Frame(i, d, False), st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF)), st.binary(max_size=8)),
    st.builds(
        lambda i, sa, d: Frame((i & ~0xFF) | sa, d, True),
        st.one_of(st.sampled_from(KNOWN_EXT), st.integers(0, 0x1FFFFFFF)),
        st.integers(0, 255),
        st.binary(max_size=8),
    ),
)


SETTINGS = load_file()


@pytest.mark.safety
@hsettings(max_examples=150, deadline=None)
@given(st.lists(frames, max_size=60))
def test_garbage_never_opens_a_valve_of_an_idle_controller(garbage):
    ctl = Controller(SETTINGS, codec_for(SETTINGS), HoldStill())
    t = 0.0
    for i, frame in enumerate(garbage):
        t += 0.001
        ctl.on_frame(frame, t)
        if i % 5 == 0:
            ctl.tick(t)
            assert all(c.state == ValveState.BLOCK and c.flow_pct == 0.0 for c in ctl.last.valve_commands)
    assert not ctl.errors


def malformed(rng: random.Random, n: int) -> list[Frame]:
    """Frames a working bus must shrug off: known ids with the wrong length, unknown ids,
    known PGNs from unknown sources, random bytes."""
    out = []
    for _ in range(n):
        kind = rng.randrange(4)
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
        if kind == 0:
            ident = rng.choice(KNOWN_IDS[1:5])
            data = data if len(data) != 6 else data + b"\x00"
            out.append(Frame(ident, data, False))
        elif kind == 1:
            out.append(Frame(rng.randrange(0x200, 0x580), data, False))
        elif kind == 2:
            ident = rng.choice(KNOWN_EXT)
            out.append(Frame((ident & ~0xFF) | rng.choice([0x01, 0x33, 0xFE]), data, True))
        else:
            out.append(Frame(rng.randrange(0x1FFFFFFF), data, True))
    return out


@pytest.mark.safety
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_malformed_frames_change_nothing_in_a_working_loop(sim_settings, seed):
    """Frames of the wrong length, unknown ids and unknown sources are ignored: the valve
    commands of a moving machine are exactly those of the same run without them."""
    garbage = malformed(random.Random(seed), 400)

    def run(inject):
        op = ScriptedOperator([Move(boom_rad=0.5, swing_rad=0.5, hold_s=5.0)])
        flows = []

        def on_step(t, ctl, sim):
            k = round(t * 1000)
            if inject and k % 7 == 0:
                ctl.on_frame(garbage[k % len(garbage)], t)
            if ctl.last is not None and k % 10 == 0:
                flows.append(tuple(ctl.last.flow_pct.values()))

        result = run_lockstep(SETTINGS, sim_settings, op, 2.0, on_step=on_step)
        return flows, result.controller.codec.drops

    with_garbage, drops = run(True)
    without, _ = run(False)
    assert with_garbage == without
    assert sum(drops.values()) >= 250  # every one of them was counted as dropped, with a reason
