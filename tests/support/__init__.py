"""Shared fakes and builders of the test suite (import them as `tests.support.<module>`)."""
