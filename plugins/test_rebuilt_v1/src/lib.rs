//! A test fixture: build 1 of the stage `rebuilt_probe` (its output's first value is 1.0), so
//! a test can put a "rebuilt" library in place of another at the same path (tests/swap.rs).

/// The constant this build differs in.
const BUILD: f64 = 1.0;

include!("../../test_rebuilt_v1/src/stage.rs");
