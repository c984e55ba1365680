// pliant_testing.hpp — test a C++ stage without the runtime, as pliant_sdk::testing::TestStage
// does for a Rust one: create it from flat settings, set its inputs by name, step it, read its
// outputs by name. It drives the stage through the same exported functions the runtime calls
// (PLIANT_EXPORT_STAGE's), so what passes here is what the runtime sees.
//
//     pliant::testing::StageUnderTest<Gain> t("gain = 2");
//     t.set_input("wrench", w);
//     t.step();                         // throws pliant::testing::Failed with the stage's message
//     const pliant_Wrench* out = t.output<pliant_Wrench>("wrench");   // nullptr: not produced
#ifndef PLIANT_TESTING_HPP
#define PLIANT_TESTING_HPP

#include <array>
#include <stdexcept>
#include <string>
#include <vector>

#include "pliant.hpp"

namespace pliant {
namespace testing {

/// A call the stage refused (STATUS_ERROR) or that threw (STATUS_PANIC), with its message and
/// the 1-based line of flat settings it is about (0: none).
struct Failed : std::runtime_error {
    pliant_Status status;
    uint32_t line;
    Failed(pliant_Status s, const std::string& m, uint32_t l) : std::runtime_error(m), status(s), line(l) {}
};

template <class T>
class StageUnderTest {
public:
    explicit StageUnderTest(const std::string& config = "", const std::string& robot = "",
                            double rate_hz = 100.0)
        : config_(config), robot_(robot) {
        pliant_CreateContext ctx{};
        ctx.robot = detail::str(robot_.c_str());
        ctx.limits = pliant_MotionLimits PLIANT_DEFAULT_LIMITS;
        ctx.rate_hz = rate_hz;
        pliant_ErrorBuf e = buffer();
        check(header()->create(detail::str(config_.c_str()), &ctx, &e, &handle_), e);
        period_ns_ = static_cast<uint64_t>(1e9 / rate_hz);
        in_.resize(Glue::n_inputs);
        out_.resize(Glue::n_outputs);
        for (size_t k = 0; k < Glue::n_inputs; ++k) {
            inputs_.push_back(pliant_InputSlot{bytes(in_[k]), PLIANT_NEVER_WRITTEN, 0});
        }
        for (size_t k = 0; k < Glue::n_outputs; ++k) {
            outputs_.push_back(pliant_OutputSlot{bytes(out_[k]), 0, 0});
        }
        pliant_TickInfo first = tick(1);
        pliant_ErrorBuf s = buffer();
        check(header()->start(handle_, &first, &s), s);
    }
    ~StageUnderTest() {
        if (handle_) {
            pliant_TickInfo last = tick(seq_);
            pliant_ErrorBuf e = buffer();
            header()->stop(handle_, &last, &e);
            header()->destroy(handle_);
        }
    }
    StageUnderTest(const StageUnderTest&) = delete;
    StageUnderTest& operator=(const StageUnderTest&) = delete;

    /// Sets input `name` to `value`, written `age` ticks ago (0: this tick).
    template <class M>
    void set_input(const char* name, const M& value, uint32_t age = 0) {
        size_t k = index(T::inputs, Glue::n_inputs, name, message<M>::type_id);
        std::memcpy(in_[k].data(), &value, sizeof(M));
        inputs_[k].staleness = age;
    }
    /// Makes input `name` never written.
    void clear_input(const char* name) {
        for (size_t k = 0; k < Glue::n_inputs; ++k)
            if (std::strcmp(T::inputs[k].name, name) == 0) inputs_[k].staleness = PLIANT_NEVER_WRITTEN;
    }
    /// One step (the next tick); throws Failed when the stage fails or throws.
    void step() {
        ++seq_;
        pliant_TickInfo t = tick(seq_);
        std::array<pliant_EventSlot, PLIANT_EVENTS_PER_STEP> events{};
        t.events = events.data();
        t.events_cap = PLIANT_EVENTS_PER_STEP;
        t.values = values_.data();
        t.n_values = static_cast<uint32_t>(values_.size());
        for (auto& o : outputs_) o.produced = 0;
        pliant_ErrorBuf e = buffer();
        pliant_Status status = header()->step(handle_, &t, inputs_.data(), inputs_.size(),
                                              outputs_.data(), outputs_.size(), &e);
        said_.assign(events.begin(), events.begin() + std::min<uint32_t>(t.events_said, PLIANT_EVENTS_PER_STEP));
        // Inputs written "this tick" are one tick older at the next.
        for (auto& i : inputs_)
            if (i.staleness != PLIANT_NEVER_WRITTEN) ++i.staleness;
        check(status, e);
    }
    /// Output `name` if the last step produced it, else nullptr.
    template <class M>
    const M* output(const char* name) const {
        size_t k = index(T::outputs, Glue::n_outputs, name, message<M>::type_id);
        return outputs_[k].produced ? reinterpret_cast<const M*>(out_[k].data()) : nullptr;
    }
    /// The events the last step said (their codes, into the stage's `events`, and numbers).
    const std::vector<pliant_EventSlot>& said() const { return said_; }
    /// Named value `k` as the last step set it.
    double value(size_t k) const { return values_.at(k); }
    uint64_t seq() const { return seq_; }

private:
    using Glue = detail::Glue<T>;
    using Buffer = std::array<uint64_t, 64>;  // 512 bytes, 8-aligned: any catalog message

    static const pliant_PluginHeader* header() { return Glue::header(); }
    static uint8_t* bytes(Buffer& b) { return reinterpret_cast<uint8_t*>(b.data()); }
    static size_t index(const Port* ports, size_t n, const char* name, uint64_t type_id) {
        for (size_t k = 0; k < n; ++k) {
            if (std::strcmp(ports[k].name, name) != 0) continue;
            if (ports[k].type_id != type_id)
                throw std::logic_error(std::string("port `") + name + "` carries " + ports[k].type_name);
            return k;
        }
        throw std::logic_error(std::string("no port named `") + name + "`");
    }
    pliant_TickInfo tick(uint64_t seq) const {
        pliant_TickInfo t{};
        t.seq = seq;
        t.stamp_ns = seq * period_ns_;
        t.period_ns = period_ns_;
        t.simulated = 1;
        return t;
    }
    pliant_ErrorBuf buffer() {
        error_.fill(0);
        return pliant_ErrorBuf{reinterpret_cast<uint8_t*>(error_.data()), error_.size(), 0, 0, 0, 0, 0};
    }
    static void check(pliant_Status s, const pliant_ErrorBuf& e) {
        if (s != PLIANT_STATUS_OK)
            throw Failed(s, std::string(reinterpret_cast<const char*>(e.ptr), e.len), e.line);
    }

    std::string config_, robot_;
    void* handle_ = nullptr;
    uint64_t seq_ = 0, period_ns_ = 10000000;
    std::vector<Buffer> in_, out_;
    std::vector<pliant_InputSlot> inputs_;
    std::vector<pliant_OutputSlot> outputs_;
    std::vector<pliant_EventSlot> said_;
    std::array<double, PLIANT_MAX_VALUES> values_{};
    std::array<char, 1024> error_{};
};

}  // namespace testing
}  // namespace pliant

#endif  // PLIANT_TESTING_HPP
