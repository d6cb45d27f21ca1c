"""Fixtures of the browser tests (defined in :mod:`e2e_support`): ``service`` (a real
``rehab serve`` subprocess), ``browser`` (headless Chromium through Playwright), ``artifacts``."""

from e2e_support import artifacts, browser, service  # noqa: F401 - pytest fixtures
