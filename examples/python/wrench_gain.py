"""wrench_gain in Python: a pliant stage — the template `pliant new stage NAME --lang python`
copies. It scales a wrench by `gain`. Edit the ports, the settings, `step`; run it with

    Stage(name: "wrench_gain", plugin: "python",
          config: (module: "examples/python/wrench_gain.py", class: "WrenchGain", gain: 1.0),
          inputs: {"wrench": "calibration.wrench"}),

and its tests with `pytest` (test_wrench_gain.py). The whole page: docs/writing-a-stage.md.
"""

import math

from pliant import ConfigError, Stage
from pliant.messages import Wrench


class WrenchGain(Stage):
    # Ports by name and catalog type (pliant.messages: Wrench, JointState, ...).
    inputs = {"wrench": Wrench}
    outputs = {"wrench": Wrench}

    def __init__(self, config, context):
        # `config` is the stage's `config: (…)` without `module` and `class`; a refused setting
        # is shown where the pipeline file writes it.
        unknown = set(config) - {"gain"}
        if unknown:
            key = sorted(unknown)[0]
            raise ConfigError(key, f"unknown field `{key}`; this stage takes: gain")
        self.gain = config.get("gain", 1.0)
        if not (isinstance(self.gain, (int, float)) and math.isfinite(self.gain) and -100.0 <= self.gain <= 100.0):
            raise ConfigError("gain", f"`gain` = {self.gain} is out of range: give a number from -100 to 100")

    def step(self, tick, inputs, outputs):
        w = inputs.fresh("wrench")
        if w is None:
            return  # stale in, stale out
        for k in range(3):
            w.force[k] *= self.gain
            w.torque[k] *= self.gain
        outputs.wrench = w
