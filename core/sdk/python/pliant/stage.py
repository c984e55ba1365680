"""A pliant stage in Python: subclass `Stage`, declare its ports, write `step`.

    from pliant import Stage, ConfigError
    from pliant.messages import Wrench, JointState, DetourProposal

    class MyRule(Stage):
        inputs = {"wrench": Wrench, "joints": JointState}
        outputs = {"proposal": DetourProposal}

        def __init__(self, config, context):
            self.gain = float(config.get("gain", 400.0))
            if not 0.0 <= self.gain <= 1e6:
                raise ConfigError("gain", f"`gain` = {self.gain} is out of range: give 0 to 1e6")

        def step(self, tick, inputs, outputs):
            w = inputs.fresh("wrench")          # None unless written this tick
            if w is None:
                return                          # nothing published: the output goes stale
            outputs.proposal = DetourProposal(point=(0.3, 0.0, -0.2), valid=1)

The pipeline file names it: `Stage(name: "detour", plugin: "python", config: (module:
"stages/my_rule.py", class: "MyRule", gain: 400.0), …)`; every other field of `config` reaches
`__init__` as a dict (numbers, strings, lists, dicts; `None`). Messages are the catalog's
(`pliant.messages`), field names and SI units as in Rust.
"""


class ConfigError(Exception):
    """A setting the stage refuses: shown located in the pipeline file at `key`."""

    def __init__(self, key, message):
        super().__init__(message)
        self.key = key
        self.message = message


class Stage:
    """The base of a Python stage. Declare `inputs` and `outputs` (name → message class)."""

    inputs = {}
    outputs = {}

    def __init__(self, config, context):
        pass

    def start(self, tick):
        """Once before the first step."""

    def step(self, tick, inputs, outputs):
        """One update: read `inputs`, set `outputs.<name> = message`."""

    def stop(self, tick):
        """Once after the last step."""


class Tick:
    """This tick: `seq` (from 1), `time` and `dt` [s], `simulated`."""

    __slots__ = ("seq", "time", "dt", "simulated")

    def __init__(self, seq, stamp_ns, period_ns, simulated):
        self.seq = seq
        self.time = stamp_ns * 1e-9
        self.dt = period_ns * 1e-9
        self.simulated = simulated


class Inputs:
    """This step's inputs by name: `inputs.wrench` (latest, or None if never written),
    `inputs.fresh("wrench")` (None unless written this tick), `inputs.staleness("wrench")`."""

    def __init__(self, values, staleness):
        object.__setattr__(self, "_values", values)
        object.__setattr__(self, "_staleness", staleness)

    def __getattr__(self, name):
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(f"no input named `{name}`; the inputs are: {', '.join(self._values)}") from None

    def fresh(self, name):
        return self._values[name] if self._staleness[name] == 0 else None

    def staleness(self, name):
        """Ticks since it was written; None if never."""
        s = self._staleness[name]
        return None if s is None else s


class Outputs:
    """This step's outputs: `outputs.proposal = DetourProposal(...)` publishes it this tick."""

    def __init__(self, types):
        object.__setattr__(self, "_types", types)
        object.__setattr__(self, "_put", {})

    def __setattr__(self, name, value):
        kind = self._types.get(name)
        if kind is None:
            raise AttributeError(f"no output named `{name}`; the outputs are: {', '.join(self._types)}")
        if not isinstance(value, kind):
            raise TypeError(f"output `{name}` carries {kind.__name__}, not {type(value).__name__}")
        self._put[name] = value
