"""What keeps one client from starving the others or the tick: `RateLimiter` (a token bucket
per key) and `RefusalLog` (one log line a second per sender for refused requests, with the
count of those not logged) (docs/operator-api.md "Limits").

Zenoh-free and clock-injected. Both are bounded in the keys they follow (MAX_KEYS): the
buckets that have filled up again are forgotten first, so traffic under ever new names cannot
grow them.
"""

from __future__ import annotations

import logging
import threading
from typing import Callable

MAX_KEYS = 256

COMMAND_RATE_PER_S = 20.0  # each operator's commands (e-stop never limited)
COMMAND_BURST = 20
QUERY_RATE_PER_S = 50.0  # each query name's (queries carry no sender)
QUERY_BURST = 50
REFUSAL_LOG_PERIOD_S = 1.0


class RateLimiter:
    """A token bucket per key: `allow(key)` takes one token, False when none is left."""

    def __init__(self, rate_per_s: float, burst: int, clock: Callable[[], float], max_keys: int = MAX_KEYS):
        self.rate_per_s = rate_per_s
        self.burst = float(burst)
        self.clock = clock
        self.max_keys = max_keys
        self._lock = threading.Lock()
        self._buckets: dict[str, tuple[float, float]] = {}  # key -> (tokens, when)
        self.refused = 0

    def allow(self, key: str) -> bool:
        now = self.clock()
        with self._lock:
            tokens, when = self._buckets.get(key, (self.burst, now))
            tokens = min(self.burst, tokens + (now - when) * self.rate_per_s)
            ok = tokens >= 1.0
            if ok:
                tokens -= 1.0
            else:
                self.refused += 1
            if key not in self._buckets and len(self._buckets) >= self.max_keys:
                self._forget_full(now)
            if key in self._buckets or len(self._buckets) < self.max_keys:
                self._buckets[key] = (tokens, now)
            return ok

    def _forget_full(self, now: float) -> None:
        full = [k for k, (t, w) in self._buckets.items() if t + (now - w) * self.rate_per_s >= self.burst]
        for k in full or list(self._buckets)[: len(self._buckets) // 2]:
            del self._buckets[k]

    def __len__(self) -> int:
        return len(self._buckets)


class RefusalLog:
    """Logs refused requests: the first of a sender in each period whole (one line, never a
    traceback), the rest counted and said with the next line."""

    def __init__(self, logger: logging.Logger, clock: Callable[[], float], period_s: float = REFUSAL_LOG_PERIOD_S,
                 max_keys: int = MAX_KEYS):
        self.log = logger
        self.clock = clock
        self.period_s = period_s
        self.max_keys = max_keys
        self._lock = threading.Lock()
        self._last: dict[str, tuple[float, int]] = {}  # sender -> (when last logged, refused since)
        self.refused = 0

    def refused_request(self, sender: str, what: str, code: str, message: str) -> None:
        now = self.clock()
        with self._lock:
            self.refused += 1
            when, since = self._last.get(sender, (-float("inf"), 0))
            if now - when < self.period_s:
                self._last[sender] = (when, since + 1)
                return
            if sender not in self._last and len(self._last) >= self.max_keys:
                self._last = {k: v for k, v in self._last.items() if now - v[0] < self.period_s}
                if len(self._last) >= self.max_keys:
                    self._last.clear()
            self._last[sender] = (now, 0)
        more = f" (and {since} more refused in the last {self.period_s:g} s)" if since else ""
        self.log.info("refused %s from %s: %s: %s%s", what, sender, code, _one_line(message), more)


def _one_line(text: str, limit: int = 300) -> str:
    text = text.replace("\n", "\\n").replace("\r", "\\r")
    return text if len(text) <= limit else text[:limit] + "..."
