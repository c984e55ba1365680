// The template's own tests: `make test`. Plain C++ with asserts, through pliant_testing.hpp,
// the same exported functions the runtime calls.
#include <cassert>
#include <cmath>
#include <cstdio>
#include <string>

#include "pliant_testing.hpp"
#include "wrench_gain.cpp"

using Under = pliant::testing::StageUnderTest<WrenchGainCpp>;

static void scales_a_fresh_wrench_and_leaves_a_stale_one_alone() {
    Under t("gain = 2.0");
    pliant_Wrench w{};
    w.force[0] = 1.0;
    w.force[1] = -2.0;
    w.force[2] = 3.0;
    t.set_input("wrench", w);
    t.step();
    const pliant_Wrench* out = t.output<pliant_Wrench>("wrench");
    assert(out && out->force[0] == 2.0 && out->force[1] == -4.0 && out->force[2] == 6.0);
    assert(t.value(0) == 2.0);
    t.step();  // not set again: one tick old now
    assert(t.output<pliant_Wrench>("wrench") == nullptr);
}

static void refuses_a_gain_out_of_range_naming_its_line() {
    try {
        Under t("gain = 1000.0\nthrow_at_tick = 0");
        assert(false && "created");
    } catch (const pliant::testing::Failed& f) {
        assert(f.status == PLIANT_STATUS_ERROR);
        assert(f.line == 1);
        assert(std::string(f.what()).find("`gain` = 1000") != std::string::npos);
    }
    try {
        Under t("gian = 2.0");
        assert(false && "created");
    } catch (const pliant::testing::Failed& f) {
        assert(std::string(f.what()).find("unknown field `gian`") != std::string::npos);
    }
}

static void an_exception_in_step_is_a_panic_with_its_message() {
    Under t("throw_at_tick = 2");
    t.step();
    try {
        t.step();
        assert(false && "stepped");
    } catch (const pliant::testing::Failed& f) {
        assert(f.status == PLIANT_STATUS_PANIC);
        assert(std::string(f.what()) == "threw: asked to throw at tick 2");
    }
}

static void a_wrench_that_is_not_a_number_is_said_not_published() {
    Under t;
    pliant_Wrench w{};
    w.force[2] = NAN;
    t.set_input("wrench", w);
    t.step();
    assert(t.output<pliant_Wrench>("wrench") == nullptr);
    assert(t.said().size() == 1 && t.said()[0].code == 0 && t.said()[0].values[0] == 1.0);
}

int main() {
    scales_a_fresh_wrench_and_leaves_a_stale_one_alone();
    refuses_a_gain_out_of_range_naming_its_line();
    an_exception_in_step_is_a_panic_with_its_message();
    a_wrench_that_is_not_a_number_is_said_not_published();
    std::puts("wrench_gain_cpp: 4 tests passed");
    return 0;
}
