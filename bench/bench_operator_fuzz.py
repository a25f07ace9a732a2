"""The operator interface under malformed traffic (issue 23): 100,000 fuzzed requests.

The daemon's side runs in a child process of its own (so that its memory is its own): a
`ZenohOperator` with the example design's work cycle, embedding a router on 127.0.0.1, and a
100 Hz thread calling `commands()` as the control loop does (as `bench operator`). The
rate limits are raised in the child, so that every payload reaches the schema (this measures
the interface, not the limit). In this process an operator "fuzz", connected and enabled,
sends the payloads of `tests.fuzzing.malformed_requests` raw, one after the other, each on
its verb's command key or its query's key (the payloads made beforehand in batches, outside
the timing). Its session keeps Zenoh's default lease: the deadman is the heartbeat, and a
short lease on a busy host drops the link, which would measure the host.

Figures: replies per second, the reply time p50/p99/max, the replies by error code (and the
count of requests not answered by one coded refusal, and of E_INTERNAL: both targets 0), and
the child's resident memory (VmRSS) before the run, after it and after 5 s idle.
"""

from __future__ import annotations

import collections
import itertools
import json
import multiprocessing
import time

import numpy as np

from bench import Figure

SEED = 2023
BATCH = 1000  # payloads made at a time, outside the timing
IDLE_S = 5.0
UNLIMITED = 1e9


def _daemon(endpoint: str, conn) -> None:
    """The child: the daemon's side of the interface until "stop" comes over `conn`; it
    answers "status" (the refusals counted and the sizes of its bounded tables), "mark"
    (tracemalloc started, a snapshot taken) and "trace" (the top growths since the mark)."""
    import threading
    import tracemalloc

    from daemon.app import build_work_cycle, load_design
    from daemon.operator.guard import RateLimiter
    from daemon.operator.server import ZenohOperator
    from daemon.operator.session import session_config
    from daemon.shared import settings as machine_settings
    from daemon.shared.settings import CONFIG_DIR, load_site_file

    settings = machine_settings.load_file()
    site = load_site_file()
    cycle = build_work_cycle(settings, site, load_design(site, CONFIG_DIR / "example-design.xml"),
                             CONFIG_DIR / "example-terrain.xml")
    daemon = ZenohOperator(settings, session_config("router", listen=[endpoint]), cycle=cycle)
    daemon.rate = RateLimiter(UNLIMITED, int(UNLIMITED), daemon.clock)
    daemon.query_rate = RateLimiter(UNLIMITED, int(UNLIMITED), daemon.clock)
    daemon.start()
    stop = threading.Event()

    def tick() -> None:  # the control loop's side: commands() every 10 ms
        while not stop.is_set():
            daemon.commands(None, time.monotonic())
            stop.wait(0.01)

    ticker = threading.Thread(target=tick, name="bench-tick")
    ticker.start()
    mark = None
    try:
        conn.send("ready")
        while True:
            what = conn.recv()
            if what == "stop":
                break
            if what == "mark":
                tracemalloc.start(10)
                mark = tracemalloc.take_snapshot()
                conn.send("marked")
            elif what == "trace":
                top = tracemalloc.take_snapshot().compare_to(mark, "traceback")[:10] if mark is not None else []
                conn.send([(s.size_diff, s.count_diff, s.traceback.format()[-6:]) for s in top])
            elif what == "status":
                conn.send({"refused": daemon.refusals.refused, "sessions": len(daemon.presence),
                           "buckets": len(daemon.rate) + len(daemon.query_rate), "events": len(daemon.recent_events())})
    finally:
        stop.set()
        ticker.join(5)
        daemon.close()


def rss_mb(pid: int) -> float:
    """A process's resident set (VmRSS), in MB (10^6 bytes)."""
    with open(f"/proc/{pid}/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024 / 1e6
    raise RuntimeError(f"no VmRSS for process {pid}")


def ask(session, key: str, payload: bytes) -> str:
    """The code of the one coded refusal a request gets, or what was wrong instead."""
    replies = list(session.get(key, payload=payload, timeout=5.0))
    if len(replies) != 1:
        return f"{len(replies)} replies"
    reply = replies[0]
    if reply.ok is not None:
        return "accepted"
    try:
        code = json.loads(reply.err.payload.to_bytes())["error"]["code"]
    except (ValueError, KeyError, TypeError):
        return "not a coded refusal"
    return code if isinstance(code, str) else "not a coded refusal"


def _measure(n: int, trace: bool = False):
    """(reply times in ms, replies by code, requests not answered by one coded refusal, the
    child's RSS in MB before/after/idle, the child's status, with `trace` its top growths)."""
    from daemon.cli._processes import free_port
    from daemon.operator import schema
    from daemon.operator.client import OperatorClient
    from daemon.operator.session import session_config
    from tests import fuzzing

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    ctx = multiprocessing.get_context("spawn")
    ours, theirs = ctx.Pipe()
    child = ctx.Process(target=_daemon, args=(endpoint, theirs), name="bench-fuzz-daemon")
    child.start()
    # Zenoh's default lease: the deadman is the heartbeat, and a host too busy to keep a
    # 300 ms lease would drop the link and leave the requests meanwhile without a machine
    client = OperatorClient(session_config("client", connect=[endpoint]), "ex01", fuzzing.FUZZ_OPERATOR)
    try:
        if not ours.poll(60.0) or ours.recv() != "ready":
            raise RuntimeError("the daemon's child process did not come up")
        client.connect()
        client.command("enable")
        keys = {(kind, name): f"backhoe/ex01/op/{fuzzing.FUZZ_OPERATOR}/cmd/{name}" if kind == "cmd"
                else f"backhoe/ex01/query/{name}" for kind, name in fuzzing.targets()}
        for kind, name, payload in fuzzing.malformed_requests(SEED + 1, 2000):  # warm up
            ask(client.session, keys[(kind, name)], payload)
        if trace:
            ours.send("mark")
            ours.recv()
        rss = {"before": rss_mb(child.pid)}
        codes: collections.Counter[str] = collections.Counter()
        times = np.empty(n)
        requests = fuzzing.malformed_requests(SEED, n)
        i = 0
        while i < n:
            batch = [(keys[(kind, name)], payload) for kind, name, payload in itertools.islice(requests, min(BATCH, n - i))]
            for key, payload in batch:
                t0 = time.perf_counter()
                codes[ask(client.session, key, payload)] += 1
                times[i] = time.perf_counter() - t0
                i += 1
        rss["after"] = rss_mb(child.pid)
        time.sleep(IDLE_S)
        rss["idle"] = rss_mb(child.pid)
        ours.send("status")
        status = ours.recv()
        top = None
        if trace:
            ours.send("trace")
            top = ours.recv()
    finally:
        ours.send("stop")  # the daemon first: its operator's leaving would be a deadman warning
        child.join(30)
        client.close()
        if child.is_alive():
            child.kill()
            child.join(5)
    wrong = sum(c for code, c in codes.items() if code not in schema.ERROR_CODES)  # accepted, no reply, several, uncoded
    return times * 1e3, codes, wrong, rss, status, top


def run(quick: bool) -> list[Figure]:
    from daemon.operator import schema

    n = 10_000 if quick else 100_000
    ms, codes, wrong, rss, _, _ = _measure(n)
    figures = [
        Figure("operator fuzz: malformed requests sent", float(n), ""),
        Figure("operator fuzz: replies per second (one client, one at a time)", n / (ms.sum() / 1e3), "/s"),
        Figure("operator fuzz: reply time median", float(np.median(ms)), "ms"),
        Figure("operator fuzz: reply time p99", float(np.percentile(ms, 99)), "ms", "< 20 ms"),
        Figure("operator fuzz: reply time max", float(ms.max()), "ms"),
        Figure("operator fuzz: requests not answered by one coded refusal", float(wrong), "", "0"),
        Figure("operator fuzz: replies E_INTERNAL", float(codes[schema.E_INTERNAL]), "", "0"),
    ]
    figures += [Figure(f"operator fuzz: replies {code}", float(count), "") for code, count in sorted(codes.items())
                if code != schema.E_INTERNAL]
    return figures + [
        Figure("operator fuzz: daemon RSS before", rss["before"], "MB"),
        Figure("operator fuzz: daemon RSS after", rss["after"], "MB"),
        Figure(f"operator fuzz: daemon RSS after {IDLE_S:g} s idle", rss["idle"], "MB"),
        Figure("operator fuzz: daemon RSS growth over the run", rss["after"] - rss["before"], "MB", "flat (a few MB)"),
    ]


if __name__ == "__main__":  # `python -m bench.bench_operator_fuzz N`: the run with the child's memory traced
    import sys

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20_000
    ms, codes, wrong, rss, status, top = _measure(n, trace=True)
    print(f"{n} requests, {n / (ms.sum() / 1e3):.0f}/s, codes {dict(codes)}, wrong {wrong}, RSS MB {rss}, daemon {status}")
    for size, count, lines in top:
        print(f"{size / 1e3:+10.1f} kB {count:+7d} blocks")
        for line in lines:
            print("    " + line)
