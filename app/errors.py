"""Domain errors and how the API renders them.

:class:`FieldError` is a validation failure of one request field against a
limit; it renders as HTTP 422 in FastAPI's own shape
(``{"detail": [{"loc": ["body", field], "msg": ..., "type": ..., "ctx": {...}}]}``)
so clients handle schema and domain errors alike. :class:`FieldErrors` collects
the errors of one validation step, so the 422 names every field that step finds
at once.
"""

from __future__ import annotations

from typing import Any


class FieldError(Exception):
    """One or more request fields break a limit (HTTP 422)."""

    def __init__(
        self, field: str, msg: str, *, limit: Any = None, source: str | None = None, loc_prefix: str = "body"
    ) -> None:
        super().__init__(f"{field}: {msg}")
        self.errors: list[dict[str, Any]] = []
        self.add(field, msg, limit=limit, source=source, loc_prefix=loc_prefix)

    def add(
        self, field: str, msg: str, *, limit: Any = None, source: str | None = None, loc_prefix: str = "body"
    ) -> "FieldError":
        """Append another field's error."""
        ctx: dict[str, Any] = {}
        if limit is not None:
            ctx["limit"] = limit
        if source is not None:
            ctx["source"] = source
        err: dict[str, Any] = {
            "type": "limit_error" if limit is not None else "value_error",
            "loc": [loc_prefix, field],
            "msg": msg,
        }
        if ctx:
            err["ctx"] = ctx
        self.errors.append(err)
        return self


class FieldErrors:
    """The :class:`FieldError` of a validation step, collected field by field and raised at its end.

    ``add`` as :meth:`FieldError.add`; :meth:`raise_any` raises the collected error, if any (its message is
    the first field's, as a :class:`FieldError` made of the first one)."""

    __slots__ = ("error",)

    def __init__(self) -> None:
        self.error: FieldError | None = None

    def __bool__(self) -> bool:
        return self.error is not None

    def add(self, field: str, msg: str, *, limit: Any = None, source: str | None = None) -> None:
        """Collect one field's error."""
        if self.error is None:
            self.error = FieldError(field, msg, limit=limit, source=source)
        else:
            self.error.add(field, msg, limit=limit, source=source)

    def raise_any(self) -> None:
        """Raise the collected :class:`FieldError`, if any field failed."""
        if self.error is not None:
            raise self.error


class Conflict(Exception):
    """A request that the current state does not allow (HTTP 409)."""


class NotFound(Exception):
    """An unknown id (HTTP 404)."""


class Unavailable(Exception):
    """The service cannot do it now (HTTP 503): a station, a runner or the store did not answer, or a
    station's runners are still being prepared. ``retry_after``: seconds after which to try again
    (``Retry-After``), when that is known."""

    def __init__(self, message: str, *, retry_after: int | None = None) -> None:
        super().__init__(message)
        self.retry_after = retry_after
