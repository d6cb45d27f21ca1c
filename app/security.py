"""Passwords (argon2id), opaque bearer tokens and the login rate limiter.

Tokens are 256-bit random strings handed to the client once; the store keeps
only their SHA-256, so a leaked database does not leak live tokens. The same
token is accepted as ``Authorization: Bearer`` or as the HttpOnly cookie
:data:`COOKIE_NAME` (the dashboard's choice).
"""

from __future__ import annotations

import hashlib
import secrets
import threading
import time
from collections import defaultdict, deque

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

COOKIE_NAME = "rehab_session"

_hasher = PasswordHasher()
#: Verified against when the user does not exist, so timing does not reveal usernames.
_DUMMY_HASH = _hasher.hash("not-a-real-password")


def hash_password(password: str) -> str:
    """argon2id hash of ``password``."""
    return _hasher.hash(password)


def verify_password(password_hash: str | None, password: str) -> bool:
    """True when ``password`` matches; constant work when the user is unknown."""
    try:
        return _hasher.verify(password_hash or _DUMMY_HASH, password) and password_hash is not None
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def new_token() -> str:
    """A fresh random token (URL-safe)."""
    return secrets.token_urlsafe(32)


def token_digest(token: str) -> str:
    """SHA-256 hex digest stored for a token."""
    return hashlib.sha256(token.encode("utf-8", "surrogatepass")).hexdigest()


def random_password() -> str:
    """A random initial password (shown once)."""
    return secrets.token_urlsafe(12)


class LoginRateLimiter:
    """Sliding-window limit on failed logins per username and per client address.

    After ``max_failures`` failures within ``window_s`` for the same key, further
    attempts are refused (HTTP 429) until the oldest failure leaves the window.
    A successful login clears the username's failures.
    """

    def __init__(self, max_failures: int = 5, window_s: float = 300.0) -> None:
        self.max_failures = max_failures
        self.window_s = window_s
        self._fail: dict[str, deque[float]] = defaultdict(deque)
        self._lock = threading.Lock()

    def _prune(self, key: str, now: float) -> deque[float]:
        q = self._fail[key]
        while q and now - q[0] > self.window_s:
            q.popleft()
        return q

    def retry_after(self, *keys: str) -> float:
        """Seconds until an attempt is allowed for all ``keys`` (0 = allowed now)."""
        now = time.monotonic()
        wait = 0.0
        with self._lock:
            for key in keys:
                q = self._prune(key, now)
                if len(q) >= self.max_failures:
                    wait = max(wait, self.window_s - (now - q[0]))
        return wait

    #: Keys kept at most (an attacker trying random usernames cannot grow memory without bound).
    MAX_KEYS = 100_000

    def failure(self, *keys: str) -> None:
        """Record a failed attempt under every key."""
        now = time.monotonic()
        with self._lock:
            if len(self._fail) > self.MAX_KEYS:
                for k in [k for k, q in self._fail.items() if not q or now - q[-1] > self.window_s]:
                    del self._fail[k]
                while len(self._fail) > self.MAX_KEYS:
                    self._fail.pop(next(iter(self._fail)))
            for key in keys:
                self._prune(key, now).append(now)

    def success(self, key: str) -> None:
        """Forget the failures recorded under ``key``."""
        with self._lock:
            self._fail.pop(key, None)
