"""Malformed traffic against the operator interface of a machine that would act (issue 23): the
daemon's ZenohOperator with the demo job's work cycle, the real control tick in lockstep with
the simulated plant, and an operator "fuzz" that is connected, has enabled the machine (READY)
and then sends the payloads of `tests.fuzzing` raw, for every verb and query, and valid
payloads on keys that are not a command's (operator ids that are not ids, wildcards, unknown
verbs and queries, the legacy key).

Every request gets exactly one reply, a coded error (one of schema.ERROR_CODES, never
E_INTERNAL), and nothing is accepted; the machine is never ACTIVE and no valve opens at any
physics step; the daemon counts no command accepted after the enable and logs no traceback.
Most of the run has the rate limits raised, so that the payloads reach the schema; a last
part has the real per-operator limit: the fuzzer is refused E_RATE_LIMITED while a second
operator's commands still get through to the inbox.

The lockstep runs on a thread of its own, paced to the wall clock (a tick every 10 ms, as in
the daemon), so that the job verbs' handlers find a tick to hand their commands to and the
operator's heartbeat keeps its deadman.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time

import pytest

from daemon.lockstep import run_lockstep
from daemon.operator import schema
from daemon.operator.client import OperatorClient
from daemon.operator.guard import COMMAND_BURST, COMMAND_RATE_PER_S, RateLimiter
from daemon.operator.session import session_config
from daemon.safety.lifecycle import Lifecycle
from sim import settings as sim_config
from tests import fuzzing
from tests.integration.test_operator_cycle import DemoJob, ground  # noqa: F401 (ground: the fixture DemoJob needs)

N_FUZZ = 3000  # the generator's requests in the main run
UNLIMITED = 1e9  # tokens a second (and burst) of the raised rate limits
REPLY_TIMEOUT_S = 5.0
READY_TIMEOUT_S = 30.0
# Where the enabled machine stays under malformed traffic: READY, or HOLD when the host was too
# busy to deliver a heartbeat within its timeout (the deadman: valves Block as in READY)
ENABLED = (Lifecycle.READY, Lifecycle.HOLD)


@pytest.fixture
def demo(settings, ground):  # noqa: F811 (the imported fixture)
    j = DemoJob(settings, ground)
    try:
        yield j
    finally:
        j.close()


@pytest.fixture
def machine_parts(demo):
    """The shared `machine` (tests/conftest.py) serves the job's work cycle and queries."""
    return {"cycle": demo.cycle, "queries": demo.queries}


class PacedLockstep:
    """The controller with the job's work cycle and the plant in lockstep on a thread, no
    faster than the wall clock; every physics step checked: never ACTIVE, every valve output
    and every flow command zero (`violations`, the first few kept)."""

    def __init__(self, settings, demo: DemoJob, op):
        self.settings, self.demo, self.op = settings, demo, op
        self.sim_settings = sim_config.load_file(None, list(sim_config.EXAMPLE_SITE_OVERRIDES))
        self._halt = threading.Event()
        self.controller = None
        self.steps = 0
        self.violations: list[str] = []
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name="lockstep-fuzz")

    def _on_step(self, t_s: float, controller, sim) -> None:
        self.controller = controller
        self.steps += 1
        life = controller.tick_fn.lifecycle
        opened = {k: v for k, v in sim.valve_outputs().items() if v != 0.0}
        flows = {k: v for k, v in (controller.last.flow_pct if controller.last else {}).items() if v != 0.0}
        if (life is Lifecycle.ACTIVE or opened or flows) and len(self.violations) < 10:
            self.violations.append(f"t={t_s:.3f} s: {life.value}, valves {opened}, flow_pct {flows}")
        ahead_s = t_s - (time.monotonic() - self._t0)
        if ahead_s > 0.005:
            time.sleep(ahead_s)

    def _run(self) -> None:
        self._t0 = time.monotonic()
        try:
            run_lockstep(self.settings, self.sim_settings, self.op, 3600.0, self.demo.site,
                         protection=self.demo.protection, until=lambda _: self._halt.is_set(),
                         on_step=self._on_step, cycle=self.demo.cycle)
        except BaseException as exc:  # reported by the test, not lost on the thread
            self.error = exc

    def lifecycle(self) -> Lifecycle | None:
        return None if self.controller is None else self.controller.tick_fn.lifecycle

    def halt(self) -> None:
        self._halt.set()
        self.thread.join(30.0)
        assert not self.thread.is_alive(), "the lockstep did not stop"
        if self.error is not None:
            raise self.error


@pytest.fixture
def fuzz_machine(settings, demo, machine):
    """The machine in lockstep, its operator "fuzz" connected and enabled (READY, placed),
    and a second operator "bob" connected; yields (machine, lockstep, fuzz, bob)."""
    run = PacedLockstep(settings, demo, machine)
    # Zenoh's default lease: the deadman is the heartbeat, and a host too busy to keep a 300 ms
    # lease would drop the link and leave the requests meanwhile without a machine to answer
    clients = [OperatorClient(session_config("client", connect=[machine.endpoint]), settings.machine.id, who)
               for who in (fuzzing.FUZZ_OPERATOR, "bob")]
    run.thread.start()
    try:
        for client in clients:
            client.connect()
        fuzz, bob = clients
        assert fuzz.command("enable")["ok"]
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not (run.lifecycle() is Lifecycle.READY and machine.machine_position() is not None):
            assert time.monotonic() < deadline, f"not READY with a position after {READY_TIMEOUT_S} s: {run.lifecycle()}"
            time.sleep(0.02)
        yield machine, run, fuzz, bob
    finally:
        for client in clients:
            client.close()
        run.halt()


def ask(client: OperatorClient, key: str, payload: bytes | None) -> list[dict | str]:
    """Every reply to one request, raw: a dict for an error reply's JSON object, the text of
    an ok reply or of an error reply that is not a JSON object."""
    replies: list[dict | str] = []
    for reply in client.session.get(key, payload=payload, timeout=REPLY_TIMEOUT_S):
        if reply.ok is not None:
            replies.append(f"ok: {reply.ok.payload.to_string()[:300]}")
            continue
        text = reply.err.payload.to_bytes()
        try:
            obj = json.loads(text)
        except ValueError:
            obj = None
        replies.append(obj if isinstance(obj, dict) else f"err, not a JSON object: {text[:300]!r}")
    return replies


class Tally:
    """The replies of a run: counts by code, and every one that breaks the rules."""

    def __init__(self) -> None:
        self.codes: collections.Counter[str] = collections.Counter()
        self.wrong: list[str] = []

    def check(self, what: str, replies: list[dict | str]) -> str | None:
        """The code of the one coded refusal in `replies`, or None (and a line in `wrong`)."""
        problem = None
        if len(replies) != 1:
            problem = f"{len(replies)} replies"
        elif isinstance(replies[0], str):
            problem = replies[0]
        else:
            reply = replies[0]
            code = (reply.get("error") or {}).get("code")
            if reply.get("ok") is not False or reply.get("v") != schema.VERSION:
                problem = f"not a refusal: {reply}"
            elif code not in schema.ERROR_CODES or code == schema.E_INTERNAL:
                problem = f"code {code}: {reply}"
            else:
                self.codes[code] += 1
                return code
        self.wrong.append(f"{what}: {problem}")
        return None


def raised_limits(machine) -> None:
    """The rate limits out of the way, so that the payloads reach the schema."""
    machine.rate = RateLimiter(UNLIMITED, int(UNLIMITED), machine.clock)
    machine.query_rate = RateLimiter(UNLIMITED, int(UNLIMITED), machine.clock)


def bad_keys(m: str) -> list[tuple[str, bytes]]:
    """Keys that are not one operator's command of one verb, or not a query, each with a
    payload that would be valid on the right key."""
    enable = json.dumps({"v": 1, "session": "0f3a9c5e"}).encode()
    estop = json.dumps({"v": 1, "reason": "fuzz"}).encode()
    stop = b'{"v":1}'
    keys = []
    for op in ("a" * 65, "fu.zz", "fuzz+1", "fuzzé", "fu~zz", "fu@zz"):  # not ids (the id is the key's)
        keys += [(f"backhoe/{m}/op/{op}/cmd/estop", estop), (f"backhoe/{m}/op/{op}/cmd/enable", enable)]
    for key in ("op/*/cmd/estop", "op/**/cmd/estop", "op/fuzz/cmd/*", "op/fu$*/cmd/estop", "op/fuzz/cmd/es$*",
                "op/*/cmd/*", "cmd/*", "cmd/es$*"):  # wildcards (a chunk's own $* is not a key: Zenoh refuses it)
        keys += [(f"backhoe/{m}/{key}", estop), (f"backhoe/{m}/{key}", stop)]
    for verb in ("explode", "ENABLE", "estop2", "enable.", "_"):  # no such verb
        keys += [(f"backhoe/{m}/op/fuzz/cmd/{verb}", stop), (f"backhoe/{m}/cmd/{verb}", stop)]
    for verb in ("enable", "stop", "reset", "disable", "set_depth"):  # the legacy key takes estop only
        keys.append((f"backhoe/{m}/cmd/{verb}", json.dumps({"v": 1, "operator": "fuzz", "depth_m": 1.0}).encode()))
    for name in ("*", "stat$*", "secrets", "STATUS", "status2"):  # no such query
        keys.append((f"backhoe/{m}/query/{name}", None))
    return keys


def no_tracebacks(caplog) -> list[str]:
    return [f"{r.name}: {r.getMessage()}" for r in caplog.records if r.exc_info is not None or r.levelno >= logging.ERROR]


@pytest.mark.safety
def test_malformed_requests_get_one_coded_refusal_each_and_nothing_moves(fuzz_machine, caplog):
    machine, run, fuzz, _ = fuzz_machine
    caplog.set_level(logging.INFO, logger="backhoe.operator")
    accepted = machine.status()["commands_accepted"]
    assert accepted >= 1  # the enable
    refused = machine.refusals.refused
    raised_limits(machine)
    tally = Tally()
    m = machine.machine_id
    sent = collections.Counter()
    for i, (kind, name, payload) in enumerate(fuzzing.malformed_requests(seed=23, n=N_FUZZ)):
        key = f"backhoe/{m}/op/{fuzzing.FUZZ_OPERATOR}/cmd/{name}" if kind == "cmd" else f"backhoe/{m}/query/{name}"
        sent[(kind, name)] += 1
        tally.check(f"#{i} {key} {payload[:120]!r}", ask(fuzz, key, payload))
        if kind == "cmd" and name != "estop" and i % 7 == 0:  # the legacy key refuses it too, whatever it is
            tally.check(f"#{i} legacy cmd/{name} {payload[:120]!r}", ask(fuzz, f"backhoe/{m}/cmd/{name}", payload))
    for key, payload in bad_keys(m):
        tally.check(f"{key} {payload!r}", ask(fuzz, key, payload))
    status = machine.status()
    assert not tally.wrong, f"{len(tally.wrong)} replies break the rules, e.g.\n" + "\n".join(tally.wrong[:20])
    assert set(sent) == set(fuzzing.targets())  # every verb and every query fuzzed
    assert tally.codes[schema.E_INVALID] > N_FUZZ // 2 and tally.codes[schema.E_TOO_LARGE] > 0
    assert tally.codes[schema.E_VERSION] > 0 and tally.codes[schema.E_UNKNOWN_VERB] > 0
    assert tally.codes[schema.E_UNKNOWN_QUERY] > 0
    assert schema.E_RATE_LIMITED not in tally.codes  # the limits were raised: every payload met the schema
    assert status["commands_accepted"] == accepted, status
    assert not status["estop"] and status["controller"] == fuzzing.FUZZ_OPERATOR and status["run"] == "idle"
    assert run.lifecycle() in ENABLED  # the machine would have acted
    assert not run.violations, run.violations
    assert run.steps > 0 and run.error is None
    assert not no_tracebacks(caplog)
    assert machine.refusals.refused - refused == sum(tally.codes.values())  # each refusal logged (or counted in the next line)


def test_at_the_real_rate_limit_the_fuzzer_is_refused_and_another_operator_gets_through(fuzz_machine, caplog):
    machine, run, fuzz, bob = fuzz_machine
    caplog.set_level(logging.INFO, logger="backhoe.operator")
    accepted = machine.status()["commands_accepted"]
    machine.rate = RateLimiter(COMMAND_RATE_PER_S, COMMAND_BURST, machine.clock)  # the daemon's own, full
    m = machine.machine_id
    fuzz_tally, bob_tally = Tally(), Tally()
    commands = (r for r in fuzzing.malformed_requests(seed=2323, n=100_000) if r[0] == "cmd" and r[1] != "estop")
    t0 = time.monotonic()
    sent = bob_sent = 0
    while sent < 400 and fuzz_tally.codes[schema.E_RATE_LIMITED] < 50:
        _, verb, payload = next(commands)
        fuzz_tally.check(f"fuzz #{sent} cmd/{verb}", ask(fuzz, f"backhoe/{m}/op/fuzz/cmd/{verb}", payload))
        if sent % 10 == 0:  # bob meanwhile, within his own limit: valid commands, not his to give
            bob_tally.check(f"bob #{bob_sent}", ask(bob, f"backhoe/{m}/op/bob/cmd/disable", b'{"v":1}'))
            bob_sent += 1
        sent += 1
    elapsed_s = time.monotonic() - t0
    assert not fuzz_tally.wrong and not bob_tally.wrong, fuzz_tally.wrong[:10] + bob_tally.wrong[:10]
    limited = fuzz_tally.codes[schema.E_RATE_LIMITED]
    assert limited == 50, (fuzz_tally.codes, elapsed_s)
    admitted = sent - limited - fuzz_tally.codes[schema.E_TOO_LARGE]  # too large: refused before the limit is asked
    assert COMMAND_BURST <= admitted <= COMMAND_BURST + COMMAND_RATE_PER_S * elapsed_s + 1, (fuzz_tally.codes, elapsed_s)
    assert bob_tally.codes == {schema.E_NOT_CONTROLLER: bob_sent}, bob_tally.codes  # past the limiter, to the inbox
    status = machine.status()
    assert status["commands_accepted"] == accepted and status["controller"] == fuzzing.FUZZ_OPERATOR
    assert run.lifecycle() in ENABLED
    assert not run.violations, run.violations
    assert not no_tracebacks(caplog)
    lines = [r for r in caplog.records if " from fuzz: " in r.getMessage()]
    assert 1 <= len(lines) <= 1 + elapsed_s / machine.refusals.period_s  # one line a second at most
