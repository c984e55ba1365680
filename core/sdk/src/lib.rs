//! # pliant-sdk: write a pliant stage plugin
//!
//! A stage is a struct with typed input and output ports, its own state, and one `step` per
//! tick. It is built as a `cdylib`, loaded by the pliant runtime from `pipeline.ron`, and talks
//! to other stages only through its ports, which point straight into shared memory.
//!
//! ```
//! use pliant_sdk::{Stage, StageError, TickInfo, Wrench, inputs, outputs, parse_config};
//!
//! #[derive(serde::Deserialize, Default)]
//! #[serde(default, deny_unknown_fields)]
//! struct Config { gain: f64 }
//!
//! inputs! { pub struct In { wrench: Wrench } }
//! outputs! { pub struct Out { scaled: Wrench } }
//!
//! pub struct Scale { gain: f64 }
//!
//! impl Stage for Scale {
//!     type Inputs<'a> = In<'a>;
//!     type Outputs<'a> = Out<'a>;
//!     fn create(config: &str) -> Result<Self, StageError> {
//!         let c: Config = parse_config(config)?;
//!         Ok(Scale { gain: c.gain })
//!     }
//!     fn step(&mut self, _tick: &mut TickInfo, i: In<'_>, mut o: Out<'_>) -> Result<(), StageError> {
//!         let Some(w) = i.wrench.fresh() else { return Ok(()) }; // stale in, stale out
//!         let mut w = *w;
//!         w.force.iter_mut().for_each(|f| *f *= self.gain);
//!         o.scaled.put(w);
//!         Ok(())
//!     }
//! }
//! pliant_sdk::export_stage!(Scale, "scale");
//! ```
//!
//! See `docs/writing-a-stage.md` in the repository for the whole page on plugins.

pub mod abi;
pub mod msg;
mod stage;
pub mod testing;

pub use abi::TickInfo;
pub use msg::*;
pub use stage::{__glue, Input, InputSet, Output, OutputSet, Stage, StageError, parse_config};
