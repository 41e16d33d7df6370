#ifndef RTAS_VULKAN_GPU_TIMER_HPP
#define RTAS_VULKAN_GPU_TIMER_HPP

// GPU time of each frame's BLAS work, measured with timestamps and read back frames later without waiting, fed
// into an rtas::cost_model (rtas/cost_model.hpp).
//
//   begin(cmd, kind) / end(cmd, kind, items, units)   around one phase of a frame (compaction copies, refits,
//                                                      builds): reset of the phase's two queries, a timestamp before
//                                                      and one after (VK_PIPELINE_STAGE_ALL_COMMANDS_BIT: written
//                                                      once every earlier command of the queue has finished)
//   collect(completed, model)                          once per frame: for frames that completed, reads their
//                                                      timestamps with vkGetQueryPoolResults without the WAIT bit
//                                                      (VK_NOT_READY: next frame) and adds one sample per phase
//   abandon(frame)                                     the frame's command buffer is never submitted: forget it
//
// One VkQueryPool (VK_QUERY_TYPE_TIMESTAMP) of `frames` sets, two queries per phase; a set belongs to one frame
// from its first begin() until its results are read (or given up on), so a recycled query is never read before
// its reset ran (the reset is in the frame's own command buffer, read only once that frame completed). A frame
// that finds no free set is not timed (stats().untimed). Timestamps need a queue family with timestampValidBits
// > 0 (VUID-vkCmdWriteTimestamp-timestampValidBits-00829): without one, available() is false and begin/end record
// nothing. Differences are taken modulo 2^timestampValidBits and scaled by timestampPeriod (ns per tick). Never
// submits or waits. Not thread-safe: one recording thread.

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/cost_model.hpp"
#include "rtas/detail/owned_state.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/dispatch.hpp"

namespace rtas::vk {

struct gpu_timer_create_info {
    // The queue family the timed command buffers are submitted to (for its timestampValidBits). With builds on a
    // second queue (async_builds), the smaller of both families' bits is used.
    std::uint32_t queue_family_index = 0;
    std::uint32_t second_queue_family_index = VK_QUEUE_FAMILY_IGNORED;
    // Frames whose timestamps may be pending at once: at least the frames in flight plus one, since a frame's are
    // read only after it completed.
    std::uint32_t frames = 4;
    // Polls of a completed frame answering VK_NOT_READY before its set is given up on (stats().given_up).
    std::uint32_t max_polls = 16;
};

// Counters and the last measured times. Plain snapshot.
struct gpu_timer_stats {
    std::uint64_t timed = 0;    // frames with at least one phase timed
    std::uint64_t untimed = 0;  // frames that found no free query set
    std::uint64_t samples = 0;  // phase samples handed to the model
    std::uint64_t given_up = 0; // frames whose timestamps never became available
    // The newest measured time of each phase (work_kind order: build, refit, compaction) and of the frame's BLAS
    // work in all, in nanoseconds, with the frame it belongs to.
    std::array<double, work_kind_count> last_ns{};
    double last_frame_ns = 0;
    std::uint64_t last_frame = 0;
};

class gpu_timer {
public:
    static constexpr std::uint32_t queries_per_set = 2 * static_cast<std::uint32_t>(work_kind_count);

    // Reads timestampPeriod and the families' timestampValidBits and creates the query pool (none when the bits are
    // 0: available() is false). `d` must outlive the timer.
    static result<gpu_timer> create(const dispatch& d, const gpu_timer_create_info& info = {}) {
        if (info.frames == 0) return make_error(errc::invalid_argument, "gpu_timer: frames must be at least 1");
        gpu_timer t;
        t.s_->d = &d;
        t.s_->info = info;
        auto p2 = make_info<VkPhysicalDeviceProperties2>(VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2);
        d.GetPhysicalDeviceProperties2(d.physical_device, &p2);
        t.s_->period_ns = static_cast<double>(p2.properties.limits.timestampPeriod);
        std::uint32_t count = 0;
        d.GetPhysicalDeviceQueueFamilyProperties(d.physical_device, &count, nullptr);
        std::vector<VkQueueFamilyProperties> families(count);
        d.GetPhysicalDeviceQueueFamilyProperties(d.physical_device, &count, families.data());
        auto bits_of = [&](std::uint32_t family) -> std::uint32_t {
            return family < count ? families[family].timestampValidBits : 0;
        };
        std::uint32_t bits = bits_of(info.queue_family_index);
        if (info.second_queue_family_index != VK_QUEUE_FAMILY_IGNORED)
            bits = std::min(bits, bits_of(info.second_queue_family_index));
        t.s_->valid_bits = bits;
        if (bits == 0 || !(t.s_->period_ns > 0)) return t; // no timestamps on this queue: not available
        auto qci = make_info<VkQueryPoolCreateInfo>(VK_STRUCTURE_TYPE_QUERY_POOL_CREATE_INFO);
        qci.queryType = VK_QUERY_TYPE_TIMESTAMP;
        qci.queryCount = info.frames * queries_per_set;
        if (VkResult r = d.CreateQueryPool(d.device, &qci, d.allocation_callbacks, &t.s_->pool); r != VK_SUCCESS)
            return make_vk_error(r, "gpu_timer: vkCreateQueryPool (timestamps) failed");
        t.s_->sets.assign(info.frames, set{});
        return t;
    }

    // Move-only (the state moves whole). Destruction destroys the query pool at once: the device must no longer use it.
    gpu_timer() = default;

    // Timestamps can be written and read (the family has timestampValidBits and the pool exists).
    bool available() const noexcept { return s_->pool != VK_NULL_HANDLE; }

    // Before recording phase `kind` of `frame` into cmd: resets the phase's two queries and writes the first
    // timestamp. The first begin of a frame takes a query set; none free: the frame is not timed (false). Call
    // end() after the phase, in the same command buffer.
    bool begin(VkCommandBuffer cmd, std::uint64_t frame, work_kind kind) {
        if (!available()) return false;
        set* st = set_of(frame);
        if (st == nullptr) return false;
        const std::uint32_t first = first_query(*st, kind);
        s_->d->CmdResetQueryPool(cmd, s_->pool, first, 2);
        s_->d->CmdWriteTimestamp(cmd, VK_PIPELINE_STAGE_ALL_COMMANDS_BIT, s_->pool, first);
        st->phases[index(kind)] = phase{true, false, 0, 0};
        return true;
    }
    // After the phase: the second timestamp, and what the phase recorded (items: builds, refits or copies; units:
    // their triangles, or the copies' source bytes). A phase that recorded no item is not sampled.
    void end(VkCommandBuffer cmd, std::uint64_t frame, work_kind kind, double items, double units) {
        if (!available()) return;
        set* st = find(frame);
        if (st == nullptr || !st->phases[index(kind)].written) return;
        const std::uint32_t first = first_query(*st, kind);
        s_->d->CmdWriteTimestamp(cmd, VK_PIPELINE_STAGE_ALL_COMMANDS_BIT, s_->pool, first + 1);
        phase& p = st->phases[index(kind)];
        p.ended = true;
        p.items = items;
        p.units = units;
    }

    // Reads the timestamps of every pending frame <= completed (no WAIT: a VK_NOT_READY frame stays pending, up to
    // max_polls times) and adds each sampled phase to `model`. Returns the samples added. A Vulkan error other than
    // VK_NOT_READY drops the frame's set and is returned.
    result<std::uint32_t> collect(std::uint64_t completed, cost_model& model) {
        std::uint32_t added = 0;
        std::optional<error> failure;
        for (set& st : s_->sets) {
            if (!st.used || st.frame > completed) continue;
            double frame_ns = 0;
            bool ready = true;
            std::array<double, work_kind_count> ns{};
            for (std::size_t k = 0; k < work_kind_count && ready; ++k) {
                const phase& p = st.phases[k];
                if (!p.written || !p.ended) continue;
                std::uint64_t ticks[2] = {};
                const VkResult r = s_->d->GetQueryPoolResults(s_->d->device, s_->pool, first_query(st, work_kind(k)), 2,
                                                              sizeof(ticks), ticks, sizeof(std::uint64_t),
                                                              VK_QUERY_RESULT_64_BIT);
                if (r == VK_NOT_READY) {
                    ready = false;
                    break;
                }
                if (r != VK_SUCCESS) {
                    if (!failure) failure = make_vk_error(r, "gpu_timer: vkGetQueryPoolResults (timestamps) failed");
                    ready = false;
                    st = set{};
                    break;
                }
                ns[k] = static_cast<double>(elapsed(ticks[0], ticks[1])) * s_->period_ns;
            }
            if (!st.used) continue; // dropped on an error
            if (!ready) {
                if (++st.polls >= s_->info.max_polls) {
                    ++s_->stats.given_up;
                    st = set{};
                }
                continue;
            }
            for (std::size_t k = 0; k < work_kind_count; ++k) {
                const phase& p = st.phases[k];
                if (!p.written || !p.ended) continue;
                frame_ns += ns[k];
                s_->stats.last_ns[k] = ns[k];
                if (model.add(work_kind(k), p.items, p.units, ns[k])) ++added;
            }
            if (st.frame >= s_->stats.last_frame) {
                s_->stats.last_frame = st.frame;
                s_->stats.last_frame_ns = frame_ns;
            }
            ++s_->stats.timed;
            st = set{};
        }
        s_->stats.samples += added;
        if (failure) return std::move(*failure);
        return added;
    }

    // `frame`'s command buffer will never be submitted: its set is free again, nothing of it is read.
    void abandon(std::uint64_t frame) noexcept {
        if (set* st = find(frame)) *st = set{};
    }

    // The last timed frame's BLAS time, in nanoseconds (0 before any).
    double last_frame_ns() const noexcept { return s_->stats.last_frame_ns; }
    const gpu_timer_stats& stats() const noexcept { return s_->stats; }
    std::uint32_t timestamp_valid_bits() const noexcept { return s_->valid_bits; }
    double timestamp_period_ns() const noexcept { return s_->period_ns; }
    VkQueryPool query_pool() const noexcept { return s_->pool; }

private:
    struct phase {
        bool written = false; // begin() recorded its reset and first timestamp
        bool ended = false;   // end() recorded the second
        double items = 0;
        double units = 0;
    };
    struct set {
        bool used = false;
        std::uint64_t frame = 0;
        std::uint32_t polls = 0;
        std::array<phase, work_kind_count> phases{};
    };

    static constexpr std::size_t index(work_kind k) noexcept { return static_cast<std::size_t>(k); }
    std::uint32_t first_query(const set& st, work_kind k) const noexcept {
        const auto slot = static_cast<std::uint32_t>(&st - s_->sets.data());
        return slot * queries_per_set + 2 * static_cast<std::uint32_t>(index(k));
    }
    set* find(std::uint64_t frame) noexcept {
        for (set& st : s_->sets)
            if (st.used && st.frame == frame) return &st;
        return nullptr;
    }
    // The frame's set, taken on its first use; nullptr when none is free (counted once per frame).
    set* set_of(std::uint64_t frame) noexcept {
        if (set* st = find(frame)) return st;
        for (set& st : s_->sets)
            if (!st.used) {
                st = set{};
                st.used = true;
                st.frame = frame;
                return &st;
            }
        if (s_->last_untimed != frame) {
            s_->last_untimed = frame;
            ++s_->stats.untimed;
        }
        return nullptr;
    }
    std::uint64_t elapsed(std::uint64_t a, std::uint64_t b) const noexcept {
        const std::uint64_t mask = s_->valid_bits >= 64 ? ~std::uint64_t{0} : (std::uint64_t{1} << s_->valid_bits) - 1;
        return (b - a) & mask;
    }

    struct state {
        const dispatch* d = nullptr;
        gpu_timer_create_info info{};
        double period_ns = 0;
        std::uint32_t valid_bits = 0;
        VkQueryPool pool = VK_NULL_HANDLE;
        std::vector<set> sets;
        std::uint64_t last_untimed = 0;
        gpu_timer_stats stats{};
    };
    rtas::detail::owned_state<state, detail::release_query_pool> s_;
};

} // namespace rtas::vk

#endif // RTAS_VULKAN_GPU_TIMER_HPP
