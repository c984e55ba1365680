//! Live stage swap: replacing a stage of a running pipeline at a tick boundary.
//!
//! Each group process runs one *swap server* thread beside its tick thread (never on it):
//! it takes requests from `pliant swap` over the pipeline's control services (and, under
//! `pliant run --watch`, from edits of the pipeline file), loads and checks the new plugin,
//! creates and starts it, and hands it to the tick thread through a one-slot channel. The
//! tick thread swaps it in before the next tick's first step — a pointer exchange, no
//! allocation, no system call — and hands the old stage back; the server stops and destroys
//! it and answers the request. The new stage's outputs start as the old stage's last ones
//! (the frame is pre-filled with the previous tick), so nothing downstream jumps.
//!
//! What may be swapped is declared in the pipeline file (`swappable: true` on the stage), and
//! the new plugin must have the same ports with the same types (the difference is spelled
//! out otherwise). A plugin that fails to load, create or start leaves the old stage running.
//!
//! Parts: [`wire`] (request, reply, record), [`admission`] (the port check, pure), [`handoff`]
//! (the channels to the tick thread), [`server`] (the thread: requests, `--watch`, libraries).
//! The scheduler depends on this module, never the other way.

pub mod admission;
pub(crate) mod handoff;
pub(crate) mod server;
pub mod wire;

pub use admission::{PortMapping, port_mapping};
pub(crate) use handoff::{FirstStep, Retired, TickSide};
pub(crate) use server::{ServerSetup, SwapServer, SwapWitness};
pub use wire::{SwapRecord, SwapReply, SwapRequest};
