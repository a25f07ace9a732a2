"""The operator interface over Zenoh on loopback: command round trip and telemetry rate.

A daemon-side `ZenohOperator` embedding a router on 127.0.0.1, driven by a 100 Hz thread
that calls `commands()` as the control loop does (so telemetry is built from live tick
results while commands arrive), and an `OperatorClient` in the same process sending
`set_depth` commands one after the other (each a validated command with its full reply).
The daemon's per-operator rate limit (20 commands a second) is raised for the run: this
measures the interface, not the limit.
Figures: round trip p50/p99/max (target p99 < 20 ms) and the telemetry rate a subscriber
receives (target 20 Hz).
"""

from __future__ import annotations

import threading
import time

import numpy as np

from bench import Figure


def _measure(settings, n: int, hold_s: float, cycle=None):
    """Round trips (ms) of n set_depth commands and the telemetry rate received meanwhile,
    with a control loop calling commands() every 10 ms (and, with `cycle`, applying the job
    verbs to the work cycle in that tick, as the service does)."""
    from daemon.cli._processes import free_port
    from daemon.operator.client import OperatorClient
    from daemon.operator.guard import RateLimiter
    from daemon.operator.schema import MAX_OPERATOR_LEASE_MS
    from daemon.operator.server import ZenohOperator
    from daemon.operator.session import session_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    daemon = ZenohOperator(settings, session_config("router", listen=[endpoint]), cycle=cycle)
    daemon.rate = RateLimiter(1e9, 10**9, daemon.clock)  # back to back, as fast as the interface replies
    daemon.start()
    stop = threading.Event()

    def tick() -> None:  # the control loop's side: commands() every 10 ms
        while not stop.is_set():
            daemon.commands(None, time.monotonic())
            stop.wait(0.01)

    ticker = threading.Thread(target=tick, name="bench-tick")
    ticker.start()
    client = OperatorClient(session_config("client", connect=[endpoint], lease_ms=MAX_OPERATOR_LEASE_MS), "ex01", "bench")
    states: list[float] = []
    try:
        client.connect()
        client.subscribe("state", lambda s: states.append(time.monotonic()))
        client.command("enable")
        for _ in range(20):  # warm up
            client.command("set_depth", depth_m=1.0)
        rtt = []
        t_begin = time.monotonic()
        n_states0 = len(states)
        for i in range(n):
            t0 = time.perf_counter()
            client.command("set_depth", depth_m=1.0 + (i % 10) * 0.1)
            rtt.append(time.perf_counter() - t0)
        time.sleep(max(0.0, hold_s - (time.monotonic() - t_begin)))
        rate = (len(states) - n_states0) / (time.monotonic() - t_begin)
    finally:
        client.close()
        stop.set()
        ticker.join(5)
        daemon.close()
    return np.asarray(rtt) * 1e3, rate


def run(quick: bool) -> list[Figure]:
    from daemon.shared import settings as machine_settings
    from daemon.app import build_work_cycle, load_design
    from daemon.shared.settings import CONFIG_DIR, load_site_file

    settings = machine_settings.load_file()
    n, hold = (300, 2.0) if quick else (3000, 10.0)
    arr, rate = _measure(settings, n, hold)
    site = load_site_file()
    cycle = build_work_cycle(settings, site, load_design(site, CONFIG_DIR / "example-design.xml"), CONFIG_DIR / "example-terrain.xml")
    job, _ = _measure(settings, n // 3, hold / 2, cycle)
    return [
        Figure("operator: command round trip median (loopback)", float(np.median(arr)), "ms"),
        Figure("operator: command round trip p99 (loopback)", float(np.percentile(arr, 99)), "ms", "< 20 ms"),
        Figure("operator: command round trip max", float(arr.max()), "ms"),
        Figure("operator: commands measured", float(arr.size), ""),
        Figure("operator: telemetry rate received (with commands flowing)", rate, "Hz", "20 Hz"),
        Figure("operator: job verb applied in the tick (set_depth on a work cycle), median", float(np.median(job)), "ms"),
        Figure("operator: job verb applied in the tick, p99", float(np.percentile(job, 99)), "ms", "< 20 ms"),
    ]
