//! Helpers for the multi-process end-to-end tests live here; the tests are in tests/.
