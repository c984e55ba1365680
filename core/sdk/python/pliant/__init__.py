"""pliant's Python side.

- `pliant.Stage`, `pliant.ConfigError`: write a stage in Python (see `pliant.stage`); the
  pipeline file runs it with `plugin: "python"`.
- `pliant.messages`: the message catalog as ctypes structures, generated from the SDK by
  `cargo run -p pliant-bindgen` (never edit it by hand).

    from pliant import messages
    w = messages.Wrench.from_buffer_copy(raw)     # 80 bytes of a pliant.Wrench/1
    w.force[2], w.header.seq, messages.SafetyMode(report.mode).name
"""

from . import messages
from .stage import ConfigError, Inputs, Outputs, Stage, Tick

__all__ = ["messages", "Stage", "ConfigError", "Tick", "Inputs", "Outputs"]
