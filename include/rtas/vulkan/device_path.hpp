#ifndef RTAS_VULKAN_DEVICE_PATH_HPP
#define RTAS_VULKAN_DEVICE_PATH_HPP

// Internal: the manager's device path (rtas/vulkan/manager.hpp's record_blas_table, device_instance_buffer,
// build_tlas_device, device_feedback): the basic_device_instances, created at manager creation when
// manager_create_info::device_instances.enabled, and its glue to the BLAS cache and the build queue:
//   create()        the device instances, and the cache's device-table mirror switched on (blas_entry_table.hpp)
//   begin_frame()   reads the feedback of completed frames (never waiting) and raises each requested mesh that is
//                   still queued to visible priority in the build queue
//   record()        this frame's table copies and feedback clear; remembers that the frame recorded them
//   abandon()       the table's runs go up again, the frame's feedback is never read
// Not thread-safe (the manager's render thread).

#include <cstdint>
#include <optional>
#include <utility>

#include <vulkan/vulkan_core.h>

#include "rtas/build_queue.hpp"
#include "rtas/frame.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/device_instances.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/manager_types.hpp"
#include "rtas/vulkan/memory.hpp"

namespace rtas::vk::detail {

template <class Cache, allocator Allocator>
class device_path {
public:
    using instances_type = basic_device_instances<Allocator>;

    // The device instances for manager_create_info's frames, TLAS options (allow_update and rebuild_every from
    // device_instances) and device_instances options; switches the cache's table mirror on. Errors: the device
    // instances'.
    result<void> create(const dispatch& d, Allocator& alloc, const manager_create_info& info, Cache& cache) {
        const device_instances_options& o = info.device_instances;
        device_instances_create_info ci;
        ci.frames_in_flight = info.frames_in_flight;
        ci.options = info.tlas;
        ci.options.allow_update = o.allow_update;
        ci.options.rebuild_every = o.rebuild_every;
        ci.options.initial_instance_capacity = o.initial_instance_capacity;
        ci.request_capacity = o.request_capacity;
        ci.initial_table_capacity = o.initial_table_capacity;
        ci.writer_stages = o.writer_stages;
        auto r = instances_type::create(d, alloc, ci);
        if (!r) return std::move(r).error();
        cache.enable_blas_table();
        t_.emplace(std::move(*r));
        return {};
    }

    instances_type* get() noexcept { return t_ ? &*t_ : nullptr; }
    const instances_type* get() const noexcept { return t_ ? &*t_ : nullptr; }
    const device_feedback& feedback() const noexcept { return feedback_; }
    // Whether `frame` recorded the table (build_tlas_device's precondition).
    bool recorded(std::uint64_t frame) const noexcept { return recorded_frame_ == frame && frame != 0; }

    // Reads every completed frame's feedback; each requested handle still queued gets `priority` in the queue.
    // O(requests read). Returns the requests raised.
    std::size_t begin_frame(std::uint64_t frame, std::uint64_t completed, const Cache& cache, build_queue& queue,
                            std::uint32_t priority) {
        if (!t_) return 0;
        std::size_t raised = 0;
        t_->read_feedback(completed, feedback_, [&](const device_feedback& f) {
            for (const blas_handle h : f.requested) {
                const auto* e = cache.get(h);
                if (e == nullptr || !cache.wants_build(h)) continue;
                queue.push(build_job{h, e->triangle_estimate, e->byte_estimate, priority, 0, frame}, frame);
                ++raised;
            }
        });
        return raised;
    }

    template <garbage_ring Sink>
    result<device_frame_view> record(VkCommandBuffer cmd, const frame_slot& slot, Cache& cache, Sink& retire) {
        auto v = t_->record_table(cmd, slot, *cache.device_table(), retire);
        if (v) recorded_frame_ = slot.frame;
        return v;
    }

    void abandon(std::uint64_t frame, Cache& cache) noexcept {
        if (!t_) return;
        if (recorded(frame)) {
            cache.device_table()->abandon();
            recorded_frame_ = 0;
        }
        t_->abandon(frame);
    }
    // Destroys the device instances (shutdown: the device is idle).
    void reset() {
        t_.reset();
        recorded_frame_ = 0;
    }

private:
    std::optional<instances_type> t_;
    device_feedback feedback_{};
    std::uint64_t recorded_frame_ = 0;
};

} // namespace rtas::vk::detail

#endif // RTAS_VULKAN_DEVICE_PATH_HPP
