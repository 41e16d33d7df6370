#ifndef RTAS_VULKAN_STATS_STRING_HPP
#define RTAS_VULKAN_STATS_STRING_HPP

// The manager's whole state as one string, for logs and bug reports (in the manner of VMA's vmaBuildStatsString):
// its counters, the cache (entries by state, resident bytes), the build queue, the deferred-delete ring, the
// allocator (when it offers stats(), as block_allocator does), the BLAS builder, the TLAS builder and the retained
// path.
//
// Keys are the stats structs' member names (manager_stats, block_allocator_stats, blas_builder_stats,
// tlas_builder_stats), plus cache (entries, resident_bytes, one count per blas_state), queue (jobs, waiting),
// deletes (pending, capacity) and device (device_budget_stats in integers: the cost model's estimates per kind as
// <kind>_ns_per_item and <kind>_ps_per_unit with <kind>_samples, timed_frames, last_frame_ns, memory_budget,
// byte_budget, compaction_enabled, compaction_saving_permille, compaction_samples, builds_without_compaction), and,
// once the retained path exists, retained (retained_tlas_stats's members, then the set: instances, slots,
// built_slots, holes (slots without a ready instance: removed or waiting for their BLAS), dead_holes (removed, below
// the built count), dirty_records, instance_capacity, and the last collect's last_decision (none / update /
// rebuild), last_reason (rtas::to_string(build_reason)), last_records, last_bytes, last_regions), and, with the
// device path enabled, device_instances (device_instances_stats's members, then the newest feedback read:
// feedback_frame, not_ready, stale, failed, requested, overflowed).
// stats_format::text: one "section:" line per part, then indented "key: value" lines.
// stats_format::json: one object, {"frame": ..., "completed_frame": ..., "shut_down": ..., "<section>": {...}};
// every value is an unsigned integer, a boolean or a fixed ASCII name (a string), every key a fixed ASCII name (no
// escaping needed).
// After shutdown() only the frame numbers, "shut_down": true and the sections that survive shutdown (manager,
// cache, queue) appear; `m` must not be a moved-from manager (asserted by its stats()). Allocates the answer; O(cached meshes). Not thread-safe with the manager's own
// calls (the render thread's).

#include <cstddef>
#include <cstdint>
#include <string>

#include "rtas/blas_cache.hpp"
#include "rtas/vulkan/manager.hpp"

namespace rtas::vk {

enum class stats_format : std::uint8_t { text, json };

namespace detail {
class stats_writer {
public:
    explicit stats_writer(stats_format f) : json_(f == stats_format::json) {
        if (json_) out_ = "{";
    }
    void value(const char* key, std::uint64_t v) { put(key, std::to_string(v)); }
    // A fixed ASCII name (no quote or backslash: written without escaping).
    void name(const char* key, const char* v) { put(key, json_ ? std::string("\"") + v + '"' : std::string(v)); }
    void flag(const char* key, bool v) { put(key, v ? "true" : "false"); }
    void begin(const char* section) {
        if (json_) {
            comma();
            out_ += '"';
            out_ += section;
            out_ += "\": {";
            first_ = true;
        } else {
            out_ += section;
            out_ += ":\n";
        }
        nested_ = true;
    }
    void end() {
        if (json_) out_ += '}';
        first_ = false;
        nested_ = false;
    }
    std::string finish() {
        if (json_) out_ += "}\n";
        return std::move(out_);
    }

private:
    void comma() {
        if (!first_) out_ += ", ";
        first_ = false;
    }
    void put(const char* key, const std::string& v) {
        if (json_) {
            comma();
            out_ += '"';
            out_ += key;
            out_ += "\": ";
            out_ += v;
        } else {
            out_ += nested_ ? "  " : "";
            out_ += key;
            out_ += ": ";
            out_ += v;
            out_ += '\n';
        }
    }

    bool json_;
    bool first_ = true;
    bool nested_ = false;
    std::string out_;
};
} // namespace detail

// The fields each section writes, by the stats structs' own member names (a field added to a struct is added here).
#define RTAS_VK_MANAGER_STATS_FIELDS(X)                                                                           \
    X(frames) X(blas_built) X(blas_failed) X(blas_refit) X(blas_compacted) X(blas_removed) X(blas_evicted)        \
    X(objects_destroyed) X(tlas_builds) X(tlas_updates) X(tlas_skipped) X(device_requests_raised)
#define RTAS_VK_MEMORY_STATS_FIELDS(X)                                                                            \
    X(device_memory_allocations) X(dedicated_allocations) X(allocate_memory_calls) X(failed_allocate_memory_calls) \
    X(bytes_reserved) X(bytes_in_use) X(live_ranges)
#define RTAS_VK_BLAS_BUILDER_STATS_FIELDS(X)                                                                      \
    X(batches) X(builds) X(updates) X(rebuilds) X(compactions) X(compaction_bytes_saved) X(scratch_growths)       \
    X(scratch_capacity) X(compaction_queries_in_use) X(compaction_queries_exhausted) X(compactions_given_up)
#define RTAS_VK_RETAINED_TLAS_STATS_FIELDS(X)                                                                     \
    X(frames) X(skipped) X(builds) X(updates) X(records_uploaded) X(bytes_uploaded) X(copy_regions) X(reader_waits) \
    X(instance_reallocations) X(storage_reallocations) X(scratch_reallocations)
#define RTAS_VK_DEVICE_INSTANCES_STATS_FIELDS(X)                                                                  \
    X(tables) X(entries_uploaded) X(copy_regions) X(builds) X(updates) X(feedback_reads) X(table_reallocations)   \
    X(instance_reallocations) X(storage_reallocations) X(scratch_reallocations) X(table_capacity)                \
    X(instance_capacity)
#define RTAS_VK_TLAS_BUILDER_STATS_FIELDS(X)                                                                      \
    X(builds) X(updates) X(instance_reallocations) X(storage_reallocations) X(scratch_reallocations)              \
    X(instance_capacity) X(scratch_size)

template <class Policy, class Allocator>
std::string stats_string(const basic_manager<Policy, Allocator>& m, stats_format format = stats_format::text) {
    detail::stats_writer w(format);
#define RTAS_VK_STATS_FIELD(name) w.value(#name, static_cast<std::uint64_t>(st.name));
    w.value("frame", m.frame());
    w.value("completed_frame", m.completed_frame());
    w.flag("shut_down", m.is_shut_down());
    {
        const manager_stats& st = m.stats();
        w.begin("manager");
        RTAS_VK_MANAGER_STATS_FIELDS(RTAS_VK_STATS_FIELD)
        w.end();
    }

    constexpr std::size_t states = static_cast<std::size_t>(blas_state::failed) + 1;
    std::uint64_t by_state[states] = {};
    m.cache().for_each([&](blas_handle, const auto& e) { ++by_state[static_cast<std::size_t>(e.state)]; });
    w.begin("cache");
    w.value("entries", m.cache().size());
    w.value("resident_bytes", m.cache().resident_bytes());
    for (std::size_t i = 0; i < states; ++i)
        if (static_cast<blas_state>(i) != blas_state::absent) w.value(to_string(static_cast<blas_state>(i)), by_state[i]);
    w.end();

    w.begin("queue");
    w.value("jobs", m.queue().size());
    w.value("waiting", m.queue().waiting_count());
    w.end();

    if (!m.is_shut_down()) {
        w.begin("deletes");
        w.value("pending", m.deletes().size());
        w.value("capacity", m.deletes().capacity());
        w.end();
        if constexpr (requires(const Allocator& a) { a.stats(); }) {
            const auto st = m.memory().stats();
            w.begin("memory");
            RTAS_VK_MEMORY_STATS_FIELDS(RTAS_VK_STATS_FIELD)
            w.end();
        }
        {
            const auto st = m.blas_builder().stats();
            w.begin("blas_builder");
            RTAS_VK_BLAS_BUILDER_STATS_FIELDS(RTAS_VK_STATS_FIELD)
            w.end();
        }
        {
            const tlas_builder_stats& st = m.tlas_builder().stats();
            w.begin("tlas_builder");
            RTAS_VK_TLAS_BUILDER_STATS_FIELDS(RTAS_VK_STATS_FIELD)
            w.end();
        }
        if (const auto* rt = m.retained_tlas(); rt != nullptr) {
            const retained_tlas_stats& st = rt->stats();
            const auto& set = rt->instances();
            const upload_plan& last = set.last_plan();
            w.begin("retained");
            RTAS_VK_RETAINED_TLAS_STATS_FIELDS(RTAS_VK_STATS_FIELD)
            w.value("instances", set.size());
            w.value("slots", set.slots());
            w.value("built_slots", set.built_slots());
            w.value("holes", set.slots() - set.size());
            w.value("dead_holes", set.status().dead_holes);
            w.value("dirty_records", set.dirty_records());
            w.value("instance_capacity", rt->instance_capacity());
            w.name("last_decision", to_string(last.decision.action));
            w.name("last_reason", to_string(last.decision.reason));
            w.value("last_records", last.records);
            w.value("last_bytes", last.bytes);
            w.value("last_regions", last.ranges.size());
            w.end();
        }
        if (const auto* di = m.device_instances(); di != nullptr) {
            const device_instances_stats st = di->stats();
            const device_feedback& fb = m.device_feedback();
            w.begin("device_instances");
            RTAS_VK_DEVICE_INSTANCES_STATS_FIELDS(RTAS_VK_STATS_FIELD)
            w.value("feedback_frame", fb.frame);
            w.value("not_ready", fb.not_ready);
            w.value("stale", fb.stale);
            w.value("failed", fb.failed);
            w.value("requested", fb.requested.size());
            w.flag("overflowed", fb.overflowed);
            w.end();
        }
        {
            const device_budget_stats st = m.device_stats();
            auto whole = [](double v) { return v > 0 ? static_cast<std::uint64_t>(v + 0.5) : std::uint64_t{0}; };
            w.begin("device");
            w.flag("timed", st.timed);
            const char* kinds[work_kind_count] = {"build", "refit", "compaction"};
            for (std::size_t k = 0; k < work_kind_count; ++k) {
                const std::string kind = kinds[k];
                w.value((kind + "_ns_per_item").c_str(), whole(st.estimate[k].per_item));
                w.value((kind + "_ps_per_unit").c_str(), whole(st.estimate[k].per_unit * 1000.0));
                w.value((kind + "_samples").c_str(), st.samples[k]);
            }
            w.value("timed_frames", st.timer.timed);
            w.value("last_frame_ns", whole(st.timer.last_frame_ns));
            w.flag("memory_budget", st.memory_budget);
            w.value("byte_budget", st.byte_budget);
            w.flag("compaction_enabled", st.compaction_enabled);
            w.value("compaction_saving_permille", whole(st.compaction_saving * 1000.0));
            w.value("compaction_samples", st.compaction_samples);
            w.value("builds_without_compaction", st.builds_without_compaction);
            w.end();
        }
    }
#undef RTAS_VK_STATS_FIELD
    return w.finish();
}

} // namespace rtas::vk

#endif // RTAS_VULKAN_STATS_STRING_HPP
