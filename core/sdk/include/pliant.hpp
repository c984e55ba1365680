// pliant.hpp — write a pliant stage in C++17. Header-only; include it in one .cpp file per
// stage and end that file with PLIANT_EXPORT_STAGE(YourStage).
//
// A stage is a class with its ports, its state and one update, as a Rust stage is:
//
//     struct Gain : pliant::Stage {
//         static constexpr const char* name = "gain_cpp";      // what pipeline.ron names
//         static constexpr const char* version = "0.1.0";
//         static constexpr bool uses_robot = false;           // true: Context::robot is read
//         static inline const pliant::Port inputs[] = {pliant::port<pliant_Wrench>("wrench")};
//         static inline const pliant::Port outputs[] = {pliant::port<pliant_Wrench>("scaled")};
//         // optional: static inline const char* const values[] = {"gain"};
//         // optional: static inline const char* const events[] = {"clipped at {} N"};
//
//         Gain(const pliant::Settings& config, const pliant::Context& context)
//             : gain(config.number("gain", 1.0)) { config.only({"gain"}); }
//         void step(pliant::Tick& tick, const pliant::Inputs& in, pliant::Outputs& out) {
//             if (const pliant_Wrench* w = in.fresh<pliant_Wrench>("wrench")) { ... out.put("scaled", v); }
//         }
//         // optional (pliant::Stage's do nothing): void start(pliant::Tick&); void stop(pliant::Tick&);
//         double gain;
//     };
//     PLIANT_EXPORT_STAGE(Gain)
//
// The config: the stage's `config: (…)` from pipeline.ron arrives as flat settings (one
// `key = value` line per number, string or flag; see pliant::Settings) — no RON parser needed.
// An error about a setting (`config.error("gain", "…")`, or a missing or mistyped one) is
// shown located in pipeline.ron, like a Rust stage's.
//
// Exceptions never cross into the runtime: pliant::Error is a failure (create refused, a step
// failed: its outputs stay stale, so the arm holds); any other exception is reported like a
// Rust panic, with the stage's name, and the stage is not stepped again.
#ifndef PLIANT_HPP
#define PLIANT_HPP

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <initializer_list>
#include <new>
#include <stdexcept>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "pliant.h"

namespace pliant {

class Tick;

/// What every stage derives from: `start` and `stop` that do nothing, for a stage that needs
/// neither. A stage adds its ports, settings and `step` (see the top of this file).
struct Stage {
    /// Once before the first step (`tick` is the first tick to come).
    void start(Tick&) {}
    /// Once after the last step.
    void stop(Tick&) {}
};

/// A port of a stage: its name and message type.
struct Port {
    const char* name;
    uint64_t type_id;
    const char* type_name;
    uint32_t size;
    uint32_t align;
};

/// The port `name` carrying message type `T` (a `pliant_…` struct of pliant.h).
template <class T>
constexpr Port port(const char* name) {
    return Port{name, message<T>::type_id, message<T>::type_name, static_cast<uint32_t>(sizeof(T)),
                static_cast<uint32_t>(alignof(T))};
}

/// Which text an error is about.
enum class Origin { Config, Robot };

/// A failure a stage reports: `create` refused, `step` or `start` failed. With a key, the
/// runtime shows it where pipeline.ron (or the robot description) sets that key.
struct Error : std::runtime_error {
    std::string key;
    Origin origin = Origin::Config;
    explicit Error(const std::string& message, std::string key_ = {}, Origin o = Origin::Config)
        : std::runtime_error(message), key(std::move(key_)), origin(o) {}
};

/// Flat settings: the stage's config (or the robot description) as `key = value` lines.
///
/// A key is the path of field names, `.`-separated, a list's element its 0-based index
/// (`joints.min.0`). A value is a number, `true`/`false`, a "string" (JSON escapes) or `none`.
class Settings {
public:
    Settings() = default;
    Settings(std::string_view text, Origin origin) : origin_(origin) {
        size_t at = 0;
        while (at < text.size()) {
            size_t end = text.find('\n', at);
            if (end == std::string_view::npos) end = text.size();
            std::string_view line = text.substr(at, end - at);
            size_t eq = line.find(" = ");
            if (eq != std::string_view::npos) {
                entries_.push_back({std::string(line.substr(0, eq)), std::string(line.substr(eq + 3))});
            } else {
                entries_.push_back({std::string(line), std::string()});
            }
            at = end + 1;
        }
    }

    /// Whether `key` is set (to anything but `none`).
    bool has(const std::string& key) const {
        const std::string* v = raw(key);
        return v && *v != "none";
    }

    /// The number at `key`; an Error naming the key when it is missing or not a number.
    double number(const std::string& key) const {
        const std::string* v = raw(key);
        if (!v || *v == "none") throw error(key, "`" + key + "` is missing: write `" + key + ": <number>`");
        return parse_number(key, *v);
    }

    /// The number at `key`, or `fallback` when it is not set.
    double number(const std::string& key, double fallback) const {
        return has(key) ? number(key) : fallback;
    }

    /// The numbers of list `key` (`key.0`, `key.1`, …); empty when it is not set.
    std::vector<double> numbers(const std::string& key) const {
        std::vector<double> out;
        for (size_t k = 0;; ++k) {
            std::string element = key + "." + std::to_string(k);
            if (!raw(element)) return out;
            out.push_back(number(element));
        }
    }

    /// The string at `key`, or `fallback`.
    std::string text(const std::string& key, const std::string& fallback = {}) const {
        const std::string* v = raw(key);
        if (!v || *v == "none") return fallback;
        if (v->size() < 2 || v->front() != '"' || v->back() != '"')
            throw error(key, "`" + key + "` = " + *v + " is not a string: write it in double quotes");
        return unescape(v->substr(1, v->size() - 2));
    }

    /// The flag at `key`, or `fallback`.
    bool flag(const std::string& key, bool fallback) const {
        const std::string* v = raw(key);
        if (!v || *v == "none") return fallback;
        if (*v == "true") return true;
        if (*v == "false") return false;
        throw error(key, "`" + key + "` = " + *v + " is not a flag: write `true` or `false`");
    }

    /// Refuses a key (or list) not among `known`, as a Rust stage's `deny_unknown_fields`.
    void only(std::initializer_list<const char*> known) const {
        for (const auto& e : entries_) {
            std::string top = e.first.substr(0, e.first.find('.'));
            bool ok = std::any_of(known.begin(), known.end(), [&](const char* k) { return top == k; });
            if (!ok) {
                std::string list;
                for (const char* k : known) list += std::string(list.empty() ? "" : ", ") + k;
                throw error(top, "unknown field `" + top + "`; this stage takes: " + list);
            }
        }
    }

    /// An Error about `key`, located where the text sets it.
    Error error(const std::string& key, const std::string& message) const {
        return Error(message, key, origin_);
    }

    /// 1-based line of `key` in the flat text (0 when it is not there).
    uint32_t line_of(const std::string& key) const {
        for (size_t k = 0; k < entries_.size(); ++k)
            if (entries_[k].first == key) return static_cast<uint32_t>(k + 1);
        // A list's first element stands for the list.
        for (size_t k = 0; k < entries_.size(); ++k)
            if (entries_[k].first.rfind(key + ".", 0) == 0) return static_cast<uint32_t>(k + 1);
        return 0;
    }

    Origin origin() const { return origin_; }

private:
    const std::string* raw(const std::string& key) const {
        for (const auto& e : entries_)
            if (e.first == key) return &e.second;
        return nullptr;
    }

    double parse_number(const std::string& key, const std::string& v) const {
        if (v == "NaN" || v == "inf" || v == "-inf") {
            throw error(key, "`" + key + "` = " + v + " is not a finite number");
        }
        char* end = nullptr;
        double x = std::strtod(v.c_str(), &end);
        if (v.empty() || end != v.c_str() + v.size())
            throw error(key, "`" + key + "` = " + v + " is not a number");
        return x;
    }

    static std::string unescape(const std::string& s) {
        std::string out;
        for (size_t k = 0; k < s.size(); ++k) {
            if (s[k] != '\\' || k + 1 == s.size()) {
                out.push_back(s[k]);
                continue;
            }
            char c = s[++k];
            out.push_back(c == 'n' ? '\n' : c == 't' ? '\t' : c == 'r' ? '\r' : c);
        }
        return out;
    }

    std::vector<std::pair<std::string, std::string>> entries_;
    Origin origin_ = Origin::Config;
};

/// What the runtime gives every stage besides its config.
struct Context {
    /// The robot description as flat settings (empty unless the stage says `uses_robot`).
    Settings robot;
    /// The motion ceilings in force.
    pliant_MotionLimits limits;
    /// The loop rate [Hz].
    double rate_hz;
};

/// This tick: its number, time, period, and what the stage says (values, events).
class Tick {
public:
    explicit Tick(pliant_TickInfo* info) : info_(info) {}
    uint64_t seq() const { return info_->seq; }
    /// Time of validity [s].
    double time() const { return static_cast<double>(info_->stamp_ns) * 1e-9; }
    /// The period [s].
    double dt() const { return static_cast<double>(info_->period_ns) * 1e-9; }
    bool simulated() const { return info_->simulated != 0; }
    /// Asks the runtime to stop after this tick.
    void request_stop() { info_->stop_request = 1; }
    /// Sets named value `k` (an index into the stage's `values`) for this tick.
    void set_value(size_t k, double v) {
        if (info_->values && k < info_->n_values) info_->values[k] = v;
    }
    /// Says event `k` (an index into the stage's `events`) with up to 4 numbers: a store into
    /// host memory, said by the runtime off the tick.
    void event(uint32_t k, std::initializer_list<double> numbers = {}) {
        if (!info_->events) return;
        uint32_t said = info_->events_said;
        if (info_->events_said != UINT32_MAX) info_->events_said += 1;
        if (said >= info_->events_cap) return;
        pliant_EventSlot& e = info_->events[said];
        e.code = k;
        e.n_values = 0;
        for (double v : numbers) {
            if (e.n_values == PLIANT_EVENT_VALUES) break;
            e.values[e.n_values++] = v;
        }
    }
    pliant_TickInfo* raw() { return info_; }

private:
    pliant_TickInfo* info_;
};

/// This step's inputs, by name (or index, in the order the stage declares them).
class Inputs {
public:
    Inputs(const Port* ports, size_t n_ports, const pliant_InputSlot* slots, size_t n)
        : ports_(ports), n_ports_(n_ports), slots_(slots), n_(n) {}

    /// The input's value if it was ever written (staleness aside), else nullptr.
    template <class T>
    const T* latest(const char* name) const {
        size_t k = index<T>(name);
        return slots_[k].staleness == PLIANT_NEVER_WRITTEN ? nullptr
                                                           : reinterpret_cast<const T*>(slots_[k].data);
    }
    /// The input's value if it was written this tick (or, on a feedback edge, the last), else nullptr.
    template <class T>
    const T* fresh(const char* name) const {
        size_t k = index<T>(name);
        return slots_[k].staleness == 0 ? reinterpret_cast<const T*>(slots_[k].data) : nullptr;
    }
    /// Ticks since the input was written (PLIANT_NEVER_WRITTEN: never).
    uint32_t staleness(const char* name) const { return slots_[find(name)].staleness; }

private:
    size_t find(const char* name) const {
        for (size_t k = 0; k < n_ports_ && k < n_; ++k)
            if (std::strcmp(ports_[k].name, name) == 0) return k;
        throw std::logic_error(std::string("no input named `") + name + "`");
    }
    template <class T>
    size_t index(const char* name) const {
        size_t k = find(name);
        if (ports_[k].type_id != message<T>::type_id)
            throw std::logic_error(std::string("input `") + name + "` is " + ports_[k].type_name +
                                   ", not " + message<T>::type_name);
        return k;
    }
    const Port* ports_;
    size_t n_ports_;
    const pliant_InputSlot* slots_;
    size_t n_;
};

/// This step's outputs, by name.
class Outputs {
public:
    Outputs(const Port* ports, size_t n_ports, pliant_OutputSlot* slots, size_t n)
        : ports_(ports), n_ports_(n_ports), slots_(slots), n_(n) {}

    /// Publishes `value` on output `name` this tick (the runtime stamps its header).
    template <class T>
    void put(const char* name, const T& value) {
        size_t k = find(name);
        if (ports_[k].type_id != message<T>::type_id)
            throw std::logic_error(std::string("output `") + name + "` is " + ports_[k].type_name +
                                   ", not " + message<T>::type_name);
        std::memcpy(slots_[k].data, &value, sizeof(T));
        slots_[k].produced = 1;
    }

private:
    size_t find(const char* name) const {
        for (size_t k = 0; k < n_ports_ && k < n_; ++k)
            if (std::strcmp(ports_[k].name, name) == 0) return k;
        throw std::logic_error(std::string("no output named `") + name + "`");
    }
    const Port* ports_;
    size_t n_ports_;
    pliant_OutputSlot* slots_;
    size_t n_;
};

namespace detail {

inline pliant_StrRef str(const char* s) {
    return pliant_StrRef{reinterpret_cast<const uint8_t*>(s), std::strlen(s)};
}
inline std::string_view view(pliant_StrRef s) {
    return s.ptr ? std::string_view(reinterpret_cast<const char*>(s.ptr), s.len) : std::string_view();
}
inline void write(pliant_ErrorBuf* e, const std::string& message, uint32_t line, uint32_t origin) {
    if (!e || !e->ptr) return;
    size_t n = std::min(message.size(), e->cap);
    while (n > 0 && n < message.size() && (static_cast<unsigned char>(message[n]) & 0xC0) == 0x80) --n;
    std::memcpy(e->ptr, message.data(), n);
    e->len = n;
    e->line = line;
    e->column = line ? 1 : 0;
    e->origin = origin;
}

template <class T, class = void> struct has_start : std::false_type {};
template <class T> struct has_start<T, std::void_t<decltype(std::declval<T&>().start(std::declval<Tick&>()))>> : std::true_type {};
template <class T, class = void> struct has_stop : std::false_type {};
template <class T> struct has_stop<T, std::void_t<decltype(std::declval<T&>().stop(std::declval<Tick&>()))>> : std::true_type {};
template <class T, class = void> struct has_values : std::false_type {};
template <class T> struct has_values<T, std::void_t<decltype(T::values)>> : std::true_type {};
template <class T, class = void> struct has_events : std::false_type {};
template <class T> struct has_events<T, std::void_t<decltype(T::events)>> : std::true_type {};

/// The live stage and the flat texts its errors are located in.
template <class T>
struct Handle {
    T stage;
};

/// Runs `f`, turning what it throws into a status: pliant::Error a failure (located by its key
/// in `config` or `robot`), anything else a panic.
template <class F>
pliant_Status guarded(pliant_ErrorBuf* e, const Settings* config, const Settings* robot, F&& f) {
    try {
        f();
        return PLIANT_STATUS_OK;
    } catch (const Error& err) {
        const Settings* s = err.origin == Origin::Robot ? robot : config;
        uint32_t line = (s && !err.key.empty()) ? s->line_of(err.key) : 0;
        write(e, err.what(), line, err.origin == Origin::Robot ? PLIANT_ORIGIN_ROBOT : PLIANT_ORIGIN_CONFIG);
        return PLIANT_STATUS_ERROR;
    } catch (const std::exception& ex) {
        write(e, std::string("threw: ") + ex.what(), 0, PLIANT_ORIGIN_CONFIG);
        return PLIANT_STATUS_PANIC;
    } catch (...) {
        write(e, "threw something that is not a std::exception", 0, PLIANT_ORIGIN_CONFIG);
        return PLIANT_STATUS_PANIC;
    }
}

template <class T>
struct Glue {
    static constexpr size_t n_inputs = sizeof(T::inputs) / sizeof(Port);
    static constexpr size_t n_outputs = sizeof(T::outputs) / sizeof(Port);

    static pliant_Status create(pliant_StrRef config, const pliant_CreateContext* context,
                                pliant_ErrorBuf* error, void** handle) {
        Settings cfg(view(config), Origin::Config);
        Settings robot(view(context->robot), Origin::Robot);
        return guarded(error, &cfg, &robot, [&] {
            Context ctx{robot, context->limits, context->rate_hz};
            *handle = new Handle<T>{T(cfg, ctx)};
        });
    }
    static pliant_Status step(void* handle, pliant_TickInfo* tick, const pliant_InputSlot* inputs,
                              size_t n_in, pliant_OutputSlot* outputs, size_t n_out,
                              pliant_ErrorBuf* error) {
        return guarded(error, nullptr, nullptr, [&] {
            Tick t(tick);
            Inputs in(T::inputs, n_inputs, inputs, n_in);
            Outputs out(T::outputs, n_outputs, outputs, n_out);
            static_cast<Handle<T>*>(handle)->stage.step(t, in, out);
        });
    }
    static pliant_Status start(void* handle, const pliant_TickInfo* tick, pliant_ErrorBuf* error) {
        return guarded(error, nullptr, nullptr, [&] {
            if constexpr (has_start<T>::value) {
                pliant_TickInfo copy = *tick;
                Tick t(&copy);
                static_cast<Handle<T>*>(handle)->stage.start(t);
            }
        });
    }
    static pliant_Status stop(void* handle, const pliant_TickInfo* tick, pliant_ErrorBuf* error) {
        return guarded(error, nullptr, nullptr, [&] {
            if constexpr (has_stop<T>::value) {
                pliant_TickInfo copy = *tick;
                Tick t(&copy);
                static_cast<Handle<T>*>(handle)->stage.stop(t);
            }
        });
    }
    static pliant_Status destroy(void* handle) {
        return guarded(nullptr, nullptr, nullptr, [&] { delete static_cast<Handle<T>*>(handle); });
    }

    /// A table of StrRefs for `names`, in storage of its own per `Which` (values, events).
    template <class Which, size_t N>
    static const pliant_StrRef* strings(const char* const (&names)[N], size_t& n) {
        static pliant_StrRef table[N];
        for (size_t k = 0; k < N; ++k) table[k] = str(names[k]);
        n = N;
        return table;
    }
    struct ValuesTable {};
    struct EventsTable {};

    static const pliant_PluginHeader* header() {
        static const pliant_PluginHeader* built = [] {
            static pliant_PortDesc in[n_inputs ? n_inputs : 1];
            static pliant_PortDesc out[n_outputs ? n_outputs : 1];
            auto desc_of = [](const Port& p) {
                return pliant_PortDesc{str(p.name), p.type_id, str(p.type_name), p.size, p.align};
            };
            for (size_t k = 0; k < n_inputs; ++k) in[k] = desc_of(T::inputs[k]);
            for (size_t k = 0; k < n_outputs; ++k) out[k] = desc_of(T::outputs[k]);
            static pliant_StageDesc desc{};
            desc.name = str(T::name);
            desc.version = str(T::version);
            desc.inputs = in;
            desc.n_inputs = n_inputs;
            desc.outputs = out;
            desc.n_outputs = n_outputs;
            desc.uses = PLIANT_USES_FLAT_SETTINGS | (T::uses_robot ? PLIANT_USES_ROBOT : 0u);
            if constexpr (has_values<T>::value) desc.values = strings<ValuesTable>(T::values, desc.n_values);
            if constexpr (has_events<T>::value) desc.events = strings<EventsTable>(T::events, desc.n_events);
            static pliant_PluginHeader h{};
            h.magic = PLIANT_MAGIC;
            h.abi_version = PLIANT_ABI_VERSION;
            h.panic_unwind = 1;  // every exception is caught at the boundary
            h.sdk_version = str(PLIANT_SDK_VERSION);
            h.target = str(PLIANT_TARGET);
            h.desc = &desc;
            h.create = &create;
            h.step = &step;
            h.destroy = &destroy;
            h.start = &start;
            h.stop = &stop;
            return &h;
        }();
        return built;
    }
};

}  // namespace detail
}  // namespace pliant

/// Exports stage class `T` as this library's one stage.
#define PLIANT_EXPORT_STAGE(T)                                                       \
    extern "C" __attribute__((visibility("default"))) const pliant_PluginHeader*    \
    pliant_stage_entry(void) {                                                       \
        return ::pliant::detail::Glue<T>::header();                                  \
    }

#endif  // PLIANT_HPP
