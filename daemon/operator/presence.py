"""Which operator sessions the machine sees alive: `Presence` (docs/operator-api.md
"Sessions and the deadman").

An operator session is live while the machine sees both its liveliness token
(``backhoe/<m>/op/<operator_id>/session/<session_id>``: it goes at once when the process dies
and its link closes) and a heartbeat on ``backhoe/<m>/op/<operator_id>/heartbeat/<session_id>``
within the last HEARTBEAT_TIMEOUT_S, timed by the machine on its own clock. The heartbeat
is what makes the deadman the machine's own: a client frozen, cut off or opened with a long
Zenoh lease keeps its token for as long as its lease says, but stops beating.

Zenoh-free and clock-injected: fed from whatever thread, read by the inbox (and on the tick
without the lock: one dictionary lookup and a float). Bounded: at most MAX_SESSIONS sessions
are followed; the stale ones make room for new ones, and when every one is live a new one is
refused (logged once), so no traffic can grow the table.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass
from typing import Callable

log = logging.getLogger("backhoe.operator")

HEARTBEAT_PERIOD_S = 0.1  # how often a client beats (docs); three beats fit in the timeout
HEARTBEAT_TIMEOUT_S = 0.3  # no beat for this long: the session is not live (the deadman's detection time)
MAX_SESSIONS = 256


@dataclass
class Session:
    """One operator session as the machine sees it."""

    operator_id: str
    session_id: str
    token: bool = False
    t_seen_s: float = -math.inf  # when the machine first saw it (token or beat)
    t_beat_s: float = -math.inf  # the last heartbeat

    def live(self, now_s: float) -> bool:
        return self.token and now_s - self.t_beat_s <= HEARTBEAT_TIMEOUT_S


class Presence:
    """The sessions of a machine's operators: tokens and heartbeats (see the module)."""

    def __init__(self, clock: Callable[[], float], max_sessions: int = MAX_SESSIONS):
        self.clock = clock
        self.max_sessions = max_sessions
        self._lock = threading.Lock()
        self._sessions: dict[tuple[str, str], Session] = {}
        self.refused = 0  # sessions not followed because the table was full of live ones

    # -- fed by the transport -----------------------------------------------------------

    def heartbeat(self, operator_id: str, session_id: str) -> None:
        now = self.clock()
        with self._lock:
            s = self._session(operator_id, session_id, now)
            if s is not None:
                s.t_beat_s = now

    def token(self, operator_id: str, session_id: str, present: bool) -> bool:
        """A session's token appeared (`present`) or went. True when this changed whether
        the operator has any token at all (its first session came, or its last went)."""
        now = self.clock()
        with self._lock:
            had = self._has_token(operator_id)
            if present:
                s = self._session(operator_id, session_id, now)
                if s is not None:
                    s.token = True
            else:
                s = self._sessions.get((operator_id, session_id))
                if s is not None:
                    s.token = False
                    s.t_beat_s = -math.inf  # a session whose token went is gone, beats or not
            return had != self._has_token(operator_id)

    def _session(self, operator_id: str, session_id: str, now: float) -> Session | None:
        key = (operator_id, session_id)
        s = self._sessions.get(key)
        if s is not None:
            return s
        if len(self._sessions) >= self.max_sessions:
            self._prune(now)
            if len(self._sessions) >= self.max_sessions:
                if self.refused == 0:
                    log.warning("operator sessions: %d followed already, all live; session %s of %s not followed",
                                self.max_sessions, session_id, operator_id)
                self.refused += 1
                return None
        s = self._sessions[key] = Session(operator_id, session_id, t_seen_s=now)
        return s

    def _prune(self, now: float) -> None:
        """Forget half the sessions that are not live: those without a token first (a
        session still holding its token would never be live again, its token's appearance
        forgotten), then the longest silent."""
        stale = [k for k, s in self._sessions.items() if not s.live(now)]
        stale.sort(key=lambda k: (self._sessions[k].token, max(self._sessions[k].t_beat_s, self._sessions[k].t_seen_s)))
        for k in stale[: max(1, len(stale) // 2)]:
            del self._sessions[k]

    def _has_token(self, operator_id: str) -> bool:
        return any(s.token for (op, _), s in self._sessions.items() if op == operator_id)

    # -- read ---------------------------------------------------------------------------

    def live(self, operator_id: str, session_id: str | None, now_s: float | None = None) -> bool:
        """Whether that session is live (a lookup, without the lock: safe from the tick)."""
        s = self._sessions.get((operator_id, session_id)) if session_id is not None else None
        return s is not None and s.live(self.clock() if now_s is None else now_s)

    def live_sessions(self, operator_id: str, now_s: float | None = None) -> list[str]:
        """The live sessions of an operator, the longest-seen first."""
        now = self.clock() if now_s is None else now_s
        with self._lock:
            found = [s for (op, _), s in self._sessions.items() if op == operator_id and s.live(now)]
        return [s.session_id for s in sorted(found, key=lambda s: s.t_seen_s)]

    def live_operators(self, now_s: float | None = None) -> dict[str, list[str]]:
        """Every operator with a live session: id -> its live sessions, longest-seen first."""
        now = self.clock() if now_s is None else now_s
        with self._lock:
            found = sorted((s for s in self._sessions.values() if s.live(now)), key=lambda s: s.t_seen_s)
        out: dict[str, list[str]] = {}
        for s in found:
            out.setdefault(s.operator_id, []).append(s.session_id)
        return dict(sorted(out.items()))

    def beat_age_s(self, operator_id: str, session_id: str, now_s: float | None = None) -> float:
        """Seconds since that session's last heartbeat (inf: none, or its token went)."""
        s = self._sessions.get((operator_id, session_id))
        return math.inf if s is None else (self.clock() if now_s is None else now_s) - s.t_beat_s

    def has_token(self, operator_id: str, session_id: str) -> bool:
        s = self._sessions.get((operator_id, session_id))
        return s is not None and s.token

    def __len__(self) -> int:
        return len(self._sessions)
