"""detour_thesis in Python: the thesis's detour rule (5.1-5.3), a port of plugins/detour_thesis.

From the wrist position x_o (forward kinematics of the measured joints) and the contact force
F (base frame), the detour point is one backward-Euler step of the free-mass model from rest,
    x_n = x_o + gain * F*dt^2/(M + B*dt),
capped at max_retreat_m and clamped into the reachable workspace. The same settings, defaults
and ranges as the Rust stage, and the same arithmetic in the same order (Python's floats are
IEEE doubles and math.sin/cos the same libm), so its proposals are the Rust stage's to the bit.

    Stage(name: "detour", plugin: "python",
          config: (module: "examples/python/detour_thesis.py", class: "DetourThesis", gain: 400.0), …)
"""

import math

from pliant import ConfigError, Stage
from pliant.messages import DetourProposal, JointState, ModeReport, Wrench

SETTINGS = {
    # name: (default, low, high, low is excluded, unit)
    "mass_kg": (2.0, 0.0, 1e3, True, "kg"),
    "damping_n_s_per_m": (20.0, 0.0, 1e5, False, "N·s/m"),
    "dt_s": (0.01, 0.0, 1.0, True, "s"),
    "gain": (400.0, 0.0, 1e6, False, ""),
    "max_retreat_m": (0.08, 0.0, 0.5, True, "m"),
    "workspace_margin_m": (0.01, 0.0, 0.5, False, "m"),
}


def mul(a, b):
    return [[(a[i][0] * b[0][j] + a[i][1] * b[1][j]) + a[i][2] * b[2][j] for j in range(3)] for i in range(3)]


def apply(a, v):
    return [(a[i][0] * v[0] + a[i][1] * v[1]) + a[i][2] * v[2] for i in range(3)]


def rx(q):
    s, c = math.sin(q), math.cos(q)
    return [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]


def ry(q):
    s, c = math.sin(q), math.cos(q)
    return [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]


def rz(q):
    s, c = math.sin(q), math.cos(q)
    return [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]


def norm(v):
    return math.sqrt((v[0] * v[0] + v[1] * v[1]) + v[2] * v[2])


class DetourThesis(Stage):
    inputs = {"wrench": Wrench, "joints": JointState, "mode": ModeReport}
    outputs = {"proposal": DetourProposal}

    def __init__(self, config, context):
        unknown = set(config) - set(SETTINGS)
        if unknown:
            key = sorted(unknown)[0]
            raise ConfigError(key, f"unknown field `{key}`; this stage takes: {', '.join(SETTINGS)}")
        for name, (default, lo, hi, above, unit) in SETTINGS.items():
            v = config.get(name, default)
            ok = isinstance(v, (int, float)) and math.isfinite(v) and (v > lo if above else v >= lo) and v <= hi
            if not ok:
                raise ConfigError(name, f"`{name}` = {v} is out of range: give a number {'above' if above else 'from'} {lo} to {hi} {unit}".rstrip())
            setattr(self, name, float(v))
        geometry = context["robot"]["geometry"]
        self.upper_arm = float(geometry["upper_arm"])
        self.forearm = float(geometry["forearm"])

    def fk(self, q):
        """Wrist position [m] of joints q (pliant-arm's ArmGeometry::fk, eq. 3.28)."""
        upper = mul(mul(ry(q[0]), rx(q[1])), rz(q[2]))
        f = apply(ry(q[3]), [0.0, 0.0, -self.forearm])
        return apply(upper, [0.0 + f[0], 0.0 + f[1], -self.upper_arm + f[2]])

    def detour_point(self, x_o, f):
        d = []
        for fk in f:
            v = (self.mass_kg * 0.0 + fk * self.dt_s) / (self.mass_kg + self.damping_n_s_per_m * self.dt_s)
            d.append(self.gain * (v * self.dt_s))
        if norm(d) > self.max_retreat_m:
            s = self.max_retreat_m / norm(d)
            d = [x * s for x in d]
        p = [x_o[0] + d[0], x_o[1] + d[1], x_o[2] + d[2]]
        n = norm(p)
        lo = abs(self.upper_arm - self.forearm) + self.workspace_margin_m
        hi = (self.upper_arm + self.forearm) - self.workspace_margin_m
        if n < 1e-12:
            return [0.0, 0.0, -lo]
        scale = min(max(n, lo), hi) / n
        return [p[0] * scale, p[1] * scale, p[2] * scale]

    def step(self, tick, inputs, outputs):
        w = inputs.fresh("wrench")
        joints = inputs.joints
        if w is None or joints is None:
            return
        f = list(w.force)
        if not all(math.isfinite(x) for x in f):
            return
        outputs.proposal = DetourProposal(point=tuple(self.detour_point(self.fk(list(joints.position)), f)), valid=1)
