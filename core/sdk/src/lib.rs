//! # pliant-sdk: write a pliant stage plugin
//!
//! A stage is a struct with typed input and output ports, its own state, and one `step` per
//! tick. It is built as a `cdylib`, loaded by the pliant runtime from `pipeline.ron`, and talks
//! to other stages only through its ports, which point straight into shared memory.
//!
//! The lifecycle of a stage ([`Stage`]): `create` (parse the config; `pliant check` does only
//! this), `start` before the first tick, `step` once per tick, `stop` after the last. Test a
//! stage without the runtime with [`testing::TestStage`].
//!
//! The complete, compiled example is the workspace's template plugin
//! `plugins/wrench_gain/src/lib.rs`, which `pliant new stage NAME` copies.
//!
//! See `docs/writing-a-stage.md` in the repository for the whole page on plugins.

#![warn(missing_docs)]

pub mod abi;
pub mod events;
pub mod files;
pub mod flat;
pub mod limits;
pub mod msg;
mod settings;
mod stage;
pub mod testing;

pub use limits::{Ceiling, MotionLimits};
pub use msg::*;
pub use settings::{Fields, number, number_or_text};
pub use stage::{
    __glue, Context, Input, InputSet, Origin, Output, OutputSet, Stage, StageError, Tick,
    parse_config, parse_robot,
};
