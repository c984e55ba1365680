// wrench_gain_cpp: a C++ pliant stage — the template `pliant new stage NAME --lang cpp`
// copies. It scales a wrench by `gain`. Edit the ports, the settings, `step`; build with
// `make`; load with PLIANT_PLUGIN_DIR=build. The whole page: docs/writing-a-stage.md.
#include <cmath>
#include <stdexcept>
#include <string>

#include "pliant.hpp"

struct WrenchGainCpp : pliant::Stage {
    // What pipeline.ron names (`plugin: "wrench_gain_cpp"`) and its version.
    static constexpr const char* name = "wrench_gain_cpp";
    static constexpr const char* version = "0.1.0";
    // true: `context.robot` holds the pipeline's robot description (flat settings).
    static constexpr bool uses_robot = false;
    // Ports by name and catalog type (pliant.h: pliant_Wrench, pliant_JointState, …).
    static inline const pliant::Port inputs[] = {pliant::port<pliant_Wrench>("wrench")};
    static inline const pliant::Port outputs[] = {pliant::port<pliant_Wrench>("wrench")};
    // Named values (`pliant echo STAGE.values`, recorded) and events (said off the tick).
    static inline const char* const values[] = {"gain"};
    static inline const char* const events[] = {"the input wrench is not a number at tick {}: nothing published"};

    double gain;
    uint64_t throw_at_tick;

    // `config` is the stage's `config: (…)` of pipeline.ron. A refused setting is shown where
    // the file writes it.
    WrenchGainCpp(const pliant::Settings& config, const pliant::Context&)
        : gain(config.number("gain", 1.0)),
          throw_at_tick(static_cast<uint64_t>(config.number("throw_at_tick", 0.0))) {
        config.only({"gain", "throw_at_tick"});
        if (!(std::isfinite(gain) && gain >= -100.0 && gain <= 100.0)) {
            throw config.error("gain", "`gain` = " + std::to_string(gain) +
                                           " is out of range: give a number from -100 to 100");
        }
    }

    // Optional: once before the first step, and after the last.
    void start(pliant::Tick&) {}
    void stop(pliant::Tick&) {}

    void step(pliant::Tick& tick, const pliant::Inputs& in, pliant::Outputs& out) {
        // To try what an exception does (`throw_at_tick: 50`): the runtime reports it with the
        // stage's name like a Rust panic and never steps the stage again; its output goes
        // stale, so a safety stage downstream holds.
        if (throw_at_tick != 0 && tick.seq() == throw_at_tick) {
            throw std::runtime_error("asked to throw at tick " + std::to_string(tick.seq()));
        }
        tick.set_value(0, gain);
        const pliant_Wrench* w = in.fresh<pliant_Wrench>("wrench");
        if (!w) return;  // stale in, stale out
        pliant_Wrench scaled = *w;
        for (int k = 0; k < 3; ++k) {
            scaled.force[k] *= gain;
            scaled.torque[k] *= gain;
        }
        if (!std::isfinite(scaled.force[0] + scaled.force[1] + scaled.force[2])) {
            tick.event(0, {static_cast<double>(tick.seq())});
            return;
        }
        out.put("wrench", scaled);
    }
};

PLIANT_EXPORT_STAGE(WrenchGainCpp)
