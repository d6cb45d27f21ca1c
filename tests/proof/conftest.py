"""The proof suite reuses the service helpers of tests/app/conftest.py (a real uvicorn server in a
thread, logins, patients, sessions), loaded as the module ``app_test_support``."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

if "app_test_support" not in sys.modules:
    _spec = importlib.util.spec_from_file_location(
        "app_test_support", Path(__file__).resolve().parents[1] / "app" / "conftest.py")
    _mod = importlib.util.module_from_spec(_spec)
    sys.modules["app_test_support"] = _mod
    _spec.loader.exec_module(_mod)
