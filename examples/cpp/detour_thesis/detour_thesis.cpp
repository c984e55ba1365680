// detour_thesis_cpp: the thesis's detour rule (5.1–5.3) in C++, a port of
// plugins/detour_thesis (Rust) through pliant.hpp. From the wrist position x_o (forward
// kinematics of the measured joints) and the contact force F (base frame), the detour point is
// one backward-Euler step of the free-mass model from rest,
//     x_n = x_o + gain · F·Δt²/(M + B·Δt),
// capped at max_retreat_m and clamped into the reachable workspace. Same settings, defaults
// and ranges as the Rust stage; the same arithmetic in the same order, so its proposals are
// the Rust stage's to the bit (tests/cpp.rs checks it with `pliant diff` on detour_1…3).
#include <array>
#include <cmath>
#include <string>

#include "pliant.hpp"

namespace {

using Vec3 = std::array<double, 3>;
using Mat3 = std::array<std::array<double, 3>, 3>;  // row-major

Mat3 mul(const Mat3& a, const Mat3& b) {
    Mat3 r{};
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) r[i][j] = (a[i][0] * b[0][j] + a[i][1] * b[1][j]) + a[i][2] * b[2][j];
    return r;
}
Vec3 mul(const Mat3& a, const Vec3& v) {
    Vec3 r{};
    for (int i = 0; i < 3; ++i) r[i] = (a[i][0] * v[0] + a[i][1] * v[1]) + a[i][2] * v[2];
    return r;
}
Mat3 rx(double q) {
    double s = std::sin(q), c = std::cos(q);
    return {{{1, 0, 0}, {0, c, -s}, {0, s, c}}};
}
Mat3 ry(double q) {
    double s = std::sin(q), c = std::cos(q);
    return {{{c, 0, s}, {0, 1, 0}, {-s, 0, c}}};
}
Mat3 rz(double q) {
    double s = std::sin(q), c = std::cos(q);
    return {{{c, -s, 0}, {s, c, 0}, {0, 0, 1}}};
}
double norm(const Vec3& v) { return std::sqrt((v[0] * v[0] + v[1] * v[1]) + v[2] * v[2]); }

/// A setting in (lo, hi] (`positive`) or [lo, hi], refused where pipeline.ron writes it.
double checked(const pliant::Settings& s, const char* key, double fallback, double lo, double hi,
               bool above_lo, const char* unit) {
    double v = s.number(key, fallback);
    bool ok = std::isfinite(v) && (above_lo ? v > lo : v >= lo) && v <= hi;
    if (!ok) {
        throw s.error(key, std::string("`") + key + "` = " + std::to_string(v) + " is out of range: give a number " +
                               (above_lo ? "above " : "from ") + std::to_string(lo) + " to " + std::to_string(hi) +
                               " " + unit);
    }
    return v;
}

}  // namespace

struct DetourThesisCpp : pliant::Stage {
    static constexpr const char* name = "detour_thesis_cpp";
    static constexpr const char* version = "0.1.0";
    static constexpr bool uses_robot = true;
    static inline const pliant::Port inputs[] = {
        pliant::port<pliant_Wrench>("wrench"),
        pliant::port<pliant_JointState>("joints"),
        pliant::port<pliant_ModeReport>("mode"),
    };
    static inline const pliant::Port outputs[] = {pliant::port<pliant_DetourProposal>("proposal")};

    double mass_kg, damping_n_s_per_m, dt_s, gain, max_retreat_m, workspace_margin_m;
    double upper_arm, forearm;

    DetourThesisCpp(const pliant::Settings& c, const pliant::Context& context)
        : mass_kg(checked(c, "mass_kg", 2.0, 0.0, 1e3, true, "kg")),
          damping_n_s_per_m(checked(c, "damping_n_s_per_m", 20.0, 0.0, 1e5, false, "N·s/m")),
          dt_s(checked(c, "dt_s", 0.01, 0.0, 1.0, true, "s")),
          gain(checked(c, "gain", 400.0, 0.0, 1e6, false, "")),
          max_retreat_m(checked(c, "max_retreat_m", 0.08, 0.0, 0.5, true, "m")),
          workspace_margin_m(checked(c, "workspace_margin_m", 0.01, 0.0, 0.5, false, "m")),
          upper_arm(context.robot.number("geometry.upper_arm")),
          forearm(context.robot.number("geometry.forearm")) {
        c.only({"mass_kg", "damping_n_s_per_m", "dt_s", "gain", "max_retreat_m", "workspace_margin_m"});
    }

    /// Wrist position [m] of joints q (the Rust stage's ArmGeometry::fk, eq. 3.28).
    Vec3 fk(const double* q) const {
        Mat3 upper = mul(mul(ry(q[0]), rx(q[1])), rz(q[2]));
        Vec3 f = mul(ry(q[3]), Vec3{0.0, 0.0, -forearm});
        return mul(upper, Vec3{0.0 + f[0], 0.0 + f[1], -upper_arm + f[2]});
    }

    /// The detour point for wrist x_o and force f.
    Vec3 detour_point(const Vec3& x_o, const Vec3& f) const {
        Vec3 d{};
        for (int k = 0; k < 3; ++k) {
            double v = (mass_kg * 0.0 + f[k] * dt_s) / (mass_kg + damping_n_s_per_m * dt_s);
            d[k] = gain * (v * dt_s);
        }
        if (norm(d) > max_retreat_m) {
            double s = max_retreat_m / norm(d);
            for (double& x : d) x *= s;
        }
        Vec3 p{x_o[0] + d[0], x_o[1] + d[1], x_o[2] + d[2]};
        double n = norm(p);
        double lo = std::fabs(upper_arm - forearm) + workspace_margin_m;
        double hi = (upper_arm + forearm) - workspace_margin_m;
        if (n < 1e-12) return {0.0, 0.0, -lo};
        double scale = std::clamp(n, lo, hi) / n;
        return {p[0] * scale, p[1] * scale, p[2] * scale};
    }

    void step(pliant::Tick&, const pliant::Inputs& in, pliant::Outputs& out) {
        const pliant_Wrench* w = in.fresh<pliant_Wrench>("wrench");
        const pliant_JointState* joints = in.latest<pliant_JointState>("joints");
        if (!w || !joints) return;
        Vec3 f{w->force[0], w->force[1], w->force[2]};
        if (!(std::isfinite(f[0]) && std::isfinite(f[1]) && std::isfinite(f[2]))) return;
        Vec3 p = detour_point(fk(joints->position), f);
        pliant_DetourProposal proposal{};
        for (int k = 0; k < 3; ++k) proposal.point[k] = p[k];
        proposal.valid = 1;
        out.put("proposal", proposal);
    }
};

PLIANT_EXPORT_STAGE(DetourThesisCpp)
