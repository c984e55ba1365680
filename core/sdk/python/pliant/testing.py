"""Test a Python stage without the runtime, as pliant_sdk::testing::TestStage does a Rust one.

    from pliant.testing import StageUnderTest
    t = StageUnderTest(MyRule, config={"gain": 2.0})
    t.set_input("wrench", Wrench(force=(1.0, 0.0, 0.0)))
    t.step()
    assert t.output("proposal").valid == 1

The stage is driven through the same code the `python` plugin runs (pliant._host), messages
passing as their bytes as in a frame, so what passes here is what the runtime does. Plain
`pytest` runs such tests.
"""

from . import _host
from .messages import DEFAULT_LIMITS


class StageUnderTest:
    """Stage class `cls` created with `config` (a dict, as the pipeline file's `config: (…)`
    without `module` and `class`), `robot` (the robot description as a dict, or None) and the
    loop rate; started."""

    def __init__(self, cls, config=None, robot=None, rate_hz=100.0):
        context = {"robot": robot, "limits": dict(DEFAULT_LIMITS), "rate_hz": rate_hz}
        self.host = _host.Host.of_class(cls, dict(config or {}), context)
        self.period_ns = int(1e9 / rate_hz)
        self.seq = 0
        self._raw = {name: None for name, _ in self.host.inputs}
        self._ages = {name: None for name, _ in self.host.inputs}
        self._outputs = {}
        self.host.start(1, self.period_ns, self.period_ns, True)

    def set_input(self, name, value, age=0):
        """Input `name` is `value`, written `age` ticks before the next step (0: that tick)."""
        if name not in self._raw:
            raise KeyError(f"no input named `{name}`; the inputs are: {', '.join(self._raw)}")
        kind = dict(self.host.inputs)[name]
        if not isinstance(value, kind):
            raise TypeError(f"input `{name}` carries {kind.__name__}, not {type(value).__name__}")
        self._raw[name] = bytes(value)
        self._ages[name] = age

    def clear_input(self, name):
        """Input `name` was never written."""
        self._raw[name] = None
        self._ages[name] = None

    def step(self):
        """One step (the next tick). What the stage raises, raises here."""
        self.seq += 1
        raw = [self._raw[name] for name, _ in self.host.inputs]
        ages = [self._ages[name] for name, _ in self.host.inputs]
        produced = self.host.step(self.seq, self.seq * self.period_ns, self.period_ns, True, raw, ages)
        self._outputs = {
            name: kind.from_buffer_copy(data)
            for (name, kind), data in zip(self.host.outputs, produced)
            if data is not None
        }
        # What was written is a tick older at the next step.
        for name, age in self._ages.items():
            if age is not None:
                self._ages[name] = age + 1
        return self._outputs

    def output(self, name):
        """Output `name` as the last step published it, or None."""
        if name not in dict(self.host.outputs):
            raise KeyError(f"no output named `{name}`")
        return self._outputs.get(name)

    def stop(self):
        self.host.stop(self.seq, self.seq * self.period_ns, self.period_ns, True)
