"""Shared study runs: the ci preset of a study, run once per session into one step cache."""

from __future__ import annotations

from pathlib import Path

import pytest

from kinbi.experiments import run_study


@pytest.fixture(scope="session")
def ci_out(tmp_path_factory) -> Path:
    """One cache for the session's ci runs (studies share datasets and models there)."""
    return tmp_path_factory.mktemp("experiments")


@pytest.fixture(scope="session")
def invariance_run(ci_out) -> dict:
    return run_study("invariance", "ci", ci_out)
