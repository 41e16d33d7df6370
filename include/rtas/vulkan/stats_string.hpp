#ifndef RTAS_VULKAN_STATS_STRING_HPP
#define RTAS_VULKAN_STATS_STRING_HPP

// The manager's whole state as one string, for logs and bug reports (in the manner of VMA's vmaBuildStatsString):
// its counters, the cache (entries by state, resident bytes), the build queue, the deferred-delete ring, the
// allocator (when it offers statistics(), as block_allocator does), the BLAS builder and the TLAS builder.
//
// stats_format::text: one "section:" line per part, then indented "key: value" lines.
// stats_format::json: one object, {"frame": ..., "completed_frame": ..., "shut_down": ..., "<section>": {...}};
// every value is an unsigned integer or a boolean, every key a fixed ASCII name (no escaping needed).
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

template <class Policy, class Allocator>
std::string stats_string(const basic_manager<Policy, Allocator>& m, stats_format format = stats_format::text) {
    detail::stats_writer w(format);
    w.value("frame", m.frame());
    w.value("completed_frame", m.completed_frame());
    w.flag("shut_down", m.is_shut_down());
    const manager_stats& s = m.stats();
    w.begin("manager");
    w.value("frames", s.frames);
    w.value("blas_built", s.blas_built);
    w.value("blas_failed", s.blas_failed);
    w.value("blas_refit", s.blas_refit);
    w.value("blas_compacted", s.blas_compacted);
    w.value("blas_removed", s.blas_removed);
    w.value("blas_evicted", s.blas_evicted);
    w.value("objects_destroyed", s.objects_destroyed);
    w.value("tlas_builds", s.tlas_builds);
    w.value("tlas_updates", s.tlas_updates);
    w.end();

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

    if (m.is_shut_down()) return w.finish();

    w.begin("deletes");
    w.value("pending", m.deletes().size());
    w.value("capacity", m.deletes().capacity());
    w.end();

    if constexpr (requires(const Allocator& a) { a.statistics(); }) {
        const auto ms = m.memory().statistics();
        w.begin("memory");
        w.value("blocks", ms.device_memory_allocations);
        w.value("dedicated_blocks", ms.dedicated_allocations);
        w.value("allocate_memory_calls", ms.allocate_memory_calls);
        w.value("failed_allocate_memory_calls", ms.failed_allocate_memory_calls);
        w.value("bytes_reserved", ms.bytes_reserved);
        w.value("bytes_in_use", ms.bytes_in_use);
        w.value("live_ranges", ms.live_ranges);
        w.end();
    }

    const auto bs = m.blas_builder().statistics();
    w.begin("blas_builder");
    w.value("batches", bs.batches);
    w.value("builds", bs.builds);
    w.value("updates", bs.updates);
    w.value("rebuilds", bs.rebuilds);
    w.value("compactions", bs.compactions);
    w.value("compaction_bytes_saved", bs.compaction_bytes_saved);
    w.value("scratch_growths", bs.scratch_growths);
    w.value("scratch_capacity", bs.scratch_capacity);
    w.value("compaction_queries_in_use", bs.compaction_queries_in_use);
    w.value("compaction_queries_exhausted", bs.compaction_queries_exhausted);
    w.end();

    const tlas_builder_stats& ts = m.tlas_builder().stats();
    w.begin("tlas_builder");
    w.value("builds", ts.builds);
    w.value("updates", ts.updates);
    w.value("instance_reallocations", ts.instance_reallocations);
    w.value("storage_reallocations", ts.storage_reallocations);
    w.value("scratch_reallocations", ts.scratch_reallocations);
    w.value("instance_capacity", ts.instance_capacity);
    w.value("scratch_size", ts.scratch_size);
    w.end();
    return w.finish();
}

} // namespace rtas::vk

#endif // RTAS_VULKAN_STATS_STRING_HPP
