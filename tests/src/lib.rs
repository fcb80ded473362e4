//! End-to-end scenario tests (see the files in tests/).
