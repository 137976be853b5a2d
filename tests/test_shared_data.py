"""The shared-data helper: a missing data folder skips a test, but fails it under CI=true with a clear message."""

from __future__ import annotations

import pytest
from _pytest.outcomes import Failed, Skipped
from kitti_data import require_shared


def test_missing_shared_data_skips_locally(tmp_path, monkeypatch):
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(Skipped, match="the rigs not available: .*nope is missing"):
        require_shared(tmp_path / "nope", "the rigs")
    assert require_shared(tmp_path, "here") == tmp_path


def test_missing_shared_data_fails_under_ci(tmp_path, monkeypatch):
    monkeypatch.setenv("CI", "true")
    with pytest.raises(Failed, match="CI=true: the rigs not available: .*nope is missing .*CALIB_APP_SHARED_DATA"):
        require_shared(tmp_path / "nope", "the rigs")
