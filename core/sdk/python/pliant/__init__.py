"""pliant's Python side: the message catalog as ctypes structures (`pliant.messages`,
generated from the SDK by `cargo run -p pliant-bindgen`; never edit it by hand).

    from pliant import messages
    w = messages.Wrench.from_buffer_copy(raw)     # 80 bytes of a pliant.Wrench/1
    w.force[2], w.header.seq, messages.SafetyMode(report.mode).name
"""

from . import messages

__all__ = ["messages"]
