"""Helpers of the ``morphable serve`` tests (HTTP calls, browser availability)."""

from __future__ import annotations

import json
import os
import shutil
import urllib.error
import urllib.request
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
#: Screenshots of the browser tests are kept here (gitignored), with the test output.
SCREENSHOTS = REPO / "test-output"
#: Scan ids of the served dataset (BU-4DFE layout: <subject>/<Emotion>/000).
SCANS = ("F001/Happy/000", "F001/Neutral/000", "M001/Neutral/000")
NO_PTS = "M001/Neutral/000"


def call(url: str, path: str, body=None, *, headers=None, timeout: float = 60.0):
    """``(status, parsed JSON or bytes, headers)`` of one request; never raises on HTTP errors."""
    data = None if body is None else json.dumps(body).encode("utf-8")
    all_headers = {"Content-Type": "application/json"} if body is not None else {}
    all_headers.update(headers or {})
    request = urllib.request.Request(url + path, data=data, headers=all_headers)
    try:
        with urllib.request.urlopen(request, timeout=timeout) as response:
            status, raw, info = response.status, response.read(), response.headers
    except urllib.error.HTTPError as error:
        status, raw, info = error.code, error.read(), error.headers
    if (info.get("Content-Type") or "").startswith("application/json"):
        return status, json.loads(raw), info
    return status, raw, info


def require_browser():
    """The chromium executable, or skip (fail under MORPHABLE_REQUIRE_BROWSER=1)."""
    missing = None
    executable = shutil.which("chromium") or shutil.which("chromium-browser")
    if executable is None:
        missing = "chromium is not installed (apt-get install chromium)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            missing = "the playwright package is not installed (pip install playwright)"
    if missing:
        if os.environ.get("MORPHABLE_REQUIRE_BROWSER") == "1":
            pytest.fail(f"browser test required but {missing}")
        pytest.skip(missing)
    return executable
