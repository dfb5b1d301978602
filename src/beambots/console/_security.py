"""Who may use the console: the one-time token, sessions, CSRF and origin checks.

The console can arm robots, so a page of another site open in the same browser must
never be able to make it do anything:

* the printed URL carries a one-time token; opening it trades the token for a session
  cookie (``HttpOnly``: no script reads it; ``SameSite=Strict``: no other site's page
  sends it) and the token is spent. With a password set (required off loopback
  without TLS), the token page asks for it too, and ``/login`` opens further sessions;
* every state-changing request (``POST``) must carry the session's CSRF token (header
  ``X-CSRF-Token`` or form field ``csrf``) AND come from the console's own origin
  (``Origin``, else ``Referer``); a request that has neither header is refused;
* the ``Host`` header must name the console itself, so a DNS-rebinding page that
  resolves its own name to 127.0.0.1 is refused before anything else.

Comparisons of secrets use :func:`hmac.compare_digest`.
"""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import urlsplit

__all__ = ["Security", "Session", "SESSION_COOKIE"]

SESSION_COOKIE = "beambots_session"
SESSION_SECONDS = 12 * 3600.0


@dataclass(frozen=True)
class Session:
    """One browser's session: its id (the cookie) and its CSRF token (given to the page)."""

    id: str
    csrf: str
    expires: float


class Security:
    """The console's sessions and request checks (thread-safe).

    Args:
        allowed_hosts: the ``host[:port]`` values a request's ``Host`` may carry; None
            (a console on every interface, which needs a password or TLS) takes any.
        scheme: ``http`` or ``https``; a state-changing request must come from
            ``<scheme>://<its own Host>``.
        password: when set, a session needs it as well as the token (or on ``/login``).
        clock: the clock sessions expire on (injectable in tests).
    """

    def __init__(self, *, allowed_hosts: set[str] | None, scheme: str = "http", password: str | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.allowed_hosts = None if allowed_hosts is None else {h.lower() for h in allowed_hosts}
        self.scheme = scheme
        self.password = password
        self._clock = clock
        self._token: str | None = secrets.token_urlsafe(24)
        self._sessions: dict[str, Session] = {}
        self._lock = threading.Lock()

    @property
    def token(self) -> str | None:
        """The one-time token still unspent (None once a session was opened with it)."""
        return self._token

    def spend_token(self, token: str | None, password: str | None = None) -> Session | None:
        """Trade the one-time token (and the password, when one is set) for a session."""
        with self._lock:
            if self._token is None or not token or not hmac.compare_digest(token, self._token):
                return None
            if not self._password_ok(password):
                return None
            self._token = None
            return self._open_locked()

    def login(self, password: str | None) -> Session | None:
        """Open a session with the password alone (only when a password is set)."""
        with self._lock:
            if self.password is None or not self._password_ok(password):
                return None
            return self._open_locked()

    def session(self, sid: str | None) -> Session | None:
        """The live session of cookie value ``sid``, or None."""
        if not sid:
            return None
        with self._lock:
            s = self._sessions.get(sid)
            if s is None:
                return None
            if s.expires <= self._clock():
                del self._sessions[sid]
                return None
            return s

    def csrf_ok(self, session: Session, sent: str | None) -> bool:
        return bool(sent) and hmac.compare_digest(sent, session.csrf)

    def host_ok(self, host: str | None) -> bool:
        if not host:
            return False
        return self.allowed_hosts is None or host.lower() in self.allowed_hosts

    def origin_ok(self, origin: str | None, referer: str | None, host: str | None) -> bool:
        """Same origin as the console at ``host``, by ``Origin``, else by ``Referer``.

        Neither header → refused: every browser this console supports sends ``Origin``
        on a ``POST``, so its absence means a client we cannot place.
        """
        if not self.host_ok(host):
            return False
        own = f"{self.scheme}://{host}".lower()
        if origin is not None:
            return origin.lower() == own
        if referer:
            parts = urlsplit(referer)
            return f"{parts.scheme}://{parts.netloc}".lower() == own
        return False

    def _password_ok(self, password: str | None) -> bool:
        if self.password is None:
            return True
        return bool(password) and hmac.compare_digest(password.encode(), self.password.encode())

    def _open_locked(self) -> Session:
        now = self._clock()
        for sid in [k for k, s in self._sessions.items() if s.expires <= now]:
            del self._sessions[sid]
        s = Session(secrets.token_urlsafe(32), secrets.token_urlsafe(32), now + SESSION_SECONDS)
        self._sessions[s.id] = s
        return s
