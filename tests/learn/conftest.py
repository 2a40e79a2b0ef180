"""Fixtures shared by the learning tests (the `lift2` dataset is in tests/conftest.py)."""
