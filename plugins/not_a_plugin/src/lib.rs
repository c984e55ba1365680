//! A shared library that is not a pliant plugin: it exports no `pliant_stage_entry`.

/// Some unrelated export, so the library is not empty.
#[unsafe(no_mangle)]
pub extern "C" fn not_a_plugin_answer() -> u32 {
    42
}
