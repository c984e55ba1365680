"""Writes robots/ur5e.urdf and robots/panda.urdf from their manufacturers' published DH tables
(kinematics only). Run from the repository's root: `python3 robots/urdf_from_dh.py`.
tests/chain.rs checks the files against the tables, composed there independently."""
import math
def urdf(name, joints, flange, comment, standard):
    # joints: list of (name, a, d, alpha, lo, hi, vel, effort); standard DH: per joint Rz(q)Tz(d)Tx(a)Rx(alpha)
    # modified DH: per joint Tx(a)Rx(alpha)Tz(d)Rz(q)
    out = ['<?xml version="1.0"?>', f'<!-- {comment} -->', f'<robot name="{name}">', '  <link name="base_link"/>']
    prev_a, prev_alpha = 0.0, 0.0
    parent = "base_link"
    for i, (jn, a, d, alpha, lo, hi, vel, eff) in enumerate(joints):
        if standard:
            oa, oal, od = prev_a, prev_alpha, d
        else:
            oa, oal, od = a, alpha, d
        x, y, z = oa, -od * math.sin(oal), od * math.cos(oal)
        child = f"link{i+1}"
        def f(v):
            return "0" if abs(v) < 1e-12 else repr(v)
        out.append(f'  <link name="{child}"/>')
        out.append(f'  <joint name="{jn}" type="revolute">')
        out.append(f'    <parent link="{parent}"/>\n    <child link="{child}"/>')
        out.append(f'    <origin xyz="{f(x)} {f(y)} {f(z)}" rpy="{f(oal)} 0 0"/>')
        out.append('    <axis xyz="0 0 1"/>')
        out.append(f'    <limit lower="{f(lo)}" upper="{f(hi)}" velocity="{f(vel)}" effort="{f(eff)}"/>')
        out.append('  </joint>')
        parent = child
        prev_a, prev_alpha = a, alpha
    if not standard:
        fa, fd, fal = flange
    if standard:
        fa, fal, fd = prev_a, prev_alpha, 0.0
    x, y, z = fa, -fd * math.sin(fal), fd * math.cos(fal)
    def f(v):
        return "0" if abs(v) < 1e-12 else repr(v)
    out.append('  <link name="flange"/>')
    out.append('  <joint name="flange_mount" type="fixed">')
    out.append(f'    <parent link="{parent}"/>\n    <child link="flange"/>')
    out.append(f'    <origin xyz="{f(x)} {f(y)} {f(z)}" rpy="{f(fal)} 0 0"/>')
    out.append('  </joint>')
    out.append('</robot>')
    return "\n".join(out) + "\n"

pi = math.pi
ur5e = [
    ("shoulder_pan_joint", 0.0, 0.1625, pi/2, -2*pi, 2*pi, pi, 150),
    ("shoulder_lift_joint", -0.425, 0.0, 0.0, -2*pi, 2*pi, pi, 150),
    ("elbow_joint", -0.3922, 0.0, 0.0, -pi, pi, pi, 150),
    ("wrist_1_joint", 0.0, 0.1333, pi/2, -2*pi, 2*pi, pi, 28),
    ("wrist_2_joint", 0.0, 0.0997, -pi/2, -2*pi, 2*pi, pi, 28),
    ("wrist_3_joint", 0.0, 0.0996, 0.0, -2*pi, 2*pi, pi, 28),
]
open("robots/ur5e.urdf","w").write(urdf("ur5e", ur5e, None,
 "Universal Robots UR5e: kinematics from the manufacturer's published DH table (standard DH, "
 "a [m]: 0, -0.425, -0.3922, 0, 0, 0; d [m]: 0.1625, 0, 0, 0.1333, 0.0997, 0.0996; alpha [rad]: "
 "pi/2, 0, 0, pi/2, -pi/2, 0), joint i = Rz(q) Tz(d) Tx(a) Rx(alpha), written as URDF origins; "
 "limits as ur_description (elbow +-pi, the rest +-2pi), 180 deg/s on every joint. Kinematics "
 "only: no meshes, no inertia. Checked against the DH table by tests/chain.rs.", True))
panda = [
    ("panda_joint1", 0.0, 0.333, 0.0, -2.8973, 2.8973, 2.1750, 87),
    ("panda_joint2", 0.0, 0.0, -pi/2, -1.7628, 1.7628, 2.1750, 87),
    ("panda_joint3", 0.0, 0.316, pi/2, -2.8973, 2.8973, 2.1750, 87),
    ("panda_joint4", 0.0825, 0.0, pi/2, -3.0718, -0.0698, 2.1750, 87),
    ("panda_joint5", -0.0825, 0.384, -pi/2, -2.8973, 2.8973, 2.6100, 12),
    ("panda_joint6", 0.0, 0.0, pi/2, -0.0175, 3.7525, 2.6100, 12),
    ("panda_joint7", 0.088, 0.0, pi/2, -2.8973, 2.8973, 2.6100, 12),
]
open("robots/panda.urdf","w").write(urdf("panda", panda, (0.0, 0.107, 0.0),
 "Franka Emika Panda: kinematics from the manufacturer's published DH table (Craig's modified "
 "DH, a [m]: 0, 0, 0, 0.0825, -0.0825, 0, 0.088, flange 0; d [m]: 0.333, 0, 0.316, 0, 0.384, 0, 0, "
 "flange 0.107; alpha [rad]: 0, -pi/2, pi/2, pi/2, -pi/2, pi/2, pi/2, flange 0), joint i = "
 "Tx(a) Rx(alpha) Tz(d) Rz(q), written as URDF origins; the published joint limits and speeds. "
 "Kinematics only: no meshes, no inertia, no hand. Checked against the DH table by tests/chain.rs.", False))
