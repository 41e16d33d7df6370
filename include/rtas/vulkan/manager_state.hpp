#ifndef RTAS_VULKAN_MANAGER_STATE_HPP
#define RTAS_VULKAN_MANAGER_STATE_HPP

// Internal: everything a basic_manager is (rtas/vulkan/manager.hpp), in one value that never moves: its parts point
// at one another (the builders and the deferred-delete ring at the allocator, the ring's deleter at the dispatch
// table), so the manager holds it by pointer, a moved manager moves the pointer, and a member added here needs no
// move code. Beside the parts, the glue that several manager calls share:
//   create_parts()     the allocator (owned, or the engine's), the ring, the BLAS and TLAS builders, the device budgets
//   request()          the cache's request, and the queue push of a miss (or the priority raise of a queued mesh)
//   retire_payload()   where the cache hands evicted and removed BLAS: the ring, and the retained set (holes)
//   forget()           after a removal: the queued build, pending refit and compaction go
//   pump_parts()       what the BLAS pump (rtas/vulkan/blas_pump.hpp) works on this frame
//   pack_draw_list()   build_tlas's packing into the frame's instance segment, growing it once if needed
// The device path's glue is device_path.hpp.
// Not thread-safe (the manager's render thread).

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <utility>

#include <vulkan/vulkan_core.h>

#include "rtas/blas_cache.hpp"
#include "rtas/build_queue.hpp"
#include "rtas/deferred_delete.hpp"
#include "rtas/frame.hpp"
#include "rtas/result.hpp"
#include "rtas/tlas_packer.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/blas_builder.hpp"
#include "rtas/vulkan/blas_pump.hpp"
#include "rtas/vulkan/device_budgets.hpp"
#include "rtas/vulkan/device_path.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/manager_types.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/retained_path.hpp"
#include "rtas/vulkan/tlas_builder.hpp"
#include "rtas/vulkan/visible_mesh_lookup.hpp"

namespace rtas::vk::detail {

template <blas_cache_policy Policy, allocator Allocator>
struct manager_state {
    using cache_type = basic_blas_cache<blas_object, Policy>;
    using ring_type = basic_deferred_delete<garbage, garbage_deleter<Allocator>>;
    using pump_type = blas_pump<cache_type, Allocator>;
    using retained_type = retained_path<cache_type, Allocator>;
    using device_type = device_path<cache_type, Allocator>;

    manager_state(const dispatch& dt, const manager_create_info& ci, Policy policy)
        : d(&dt), info(ci), cache(ci.cache, std::move(policy)), queue(ci.queue), packer(ci.packer),
          contract(ci.frames_in_flight) {}

    const dispatch* d = nullptr;
    manager_create_info info{};
    std::optional<Allocator> owned_alloc;
    Allocator* alloc = nullptr;
    std::optional<ring_type> ring;   // empty: shut down
    cache_type cache;
    build_queue queue;
    tlas_packer packer;
    std::optional<basic_blas_builder<Allocator>> blas;
    std::optional<basic_blas_builder<Allocator>> refit_blas; // async builds only: refits' own scratch
    std::optional<basic_tlas_builder<Allocator>> tlas;
    std::optional<device_budgets> budgets; // GPU time, memory budget, compaction advice, async builds
    retained_type retained;          // the retained TLAS, created on first use, and its set
    device_type device;              // the device path (device_instances.enabled)
    frame_contract contract;         // the frame numbers (frame(), completed_frame()) and the per-frame slots
    VkAccelerationStructureKHR current_tlas = VK_NULL_HANDLE; // this frame's TLAS: null until its build succeeded
    manager_stats stats{};
    pump_type pump;                  // pending refits and compactions, the frame's written BLAS
    frame_problems problems{};       // this frame's in-band errors (problems())

    // manager::create after its argument checks. Errors: the allocator's, the builders'.
    result<void> create_parts(Allocator* external_allocator) {
        if (external_allocator != nullptr) {
            alloc = external_allocator;
        } else {
            if constexpr (requires { Allocator::create(*d, info.memory); }) {
                auto a = Allocator::create(*d, info.memory);
                if (!a) return std::move(a).error();
                owned_alloc.emplace(std::move(*a));
                alloc = &*owned_alloc;
            } else {
                return make_error(errc::invalid_argument, "manager: this Allocator type needs external_allocator");
            }
        }
        ring.emplace(info.deletes, garbage_deleter<Allocator>{d, alloc});
        auto b = basic_blas_builder<Allocator>::create(*d, *alloc, info.blas);
        if (!b) return std::move(b).error();
        blas.emplace(std::move(*b));
        cache.set_surface_limits(blas->validator().limits()); // reject at request() what the builder would
        auto db = device_budgets::create(*d, info.device, info.frames_in_flight);
        if (!db) return std::move(db).error();
        budgets.emplace(std::move(*db));
        if (info.device.async.enabled) { // refits keep their own scratch: the build queue's is never shared
            blas_builder_create_info refit_info = info.blas;
            refit_info.compaction_query_capacity = 0; // it never builds a new BLAS: no query pool
            auto rb = basic_blas_builder<Allocator>::create(*d, *alloc, refit_info);
            if (!rb) return std::move(rb).error();
            refit_blas.emplace(std::move(*rb));
        }
        auto t = basic_tlas_builder<Allocator>::create(*d, *alloc, {info.frames_in_flight, info.tlas});
        if (!t) return std::move(t).error();
        tlas.emplace(std::move(*t));
        if (info.device_instances.enabled)
            if (auto r = device.create(*d, *alloc, info, cache); !r) return r;
        return {};
    }

    template <class MeshRef>
    result<blas_lookup> request(const MeshRef& mesh, std::uint32_t priority) {
        auto r = cache.request(mesh, contract.frame(), retire_payload());
        if (r && r->state == blas_state::queued) // new: queued; already queued: priority raised if higher
            queue.push(build_job{r->handle, r->triangles, r->bytes, priority, 0, contract.frame()}, contract.frame());
        return r;
    }

    // The cache hands evicted and removed payloads here; they are destroyed once this frame completes. With the
    // key: the mesh's retained instances become holes this frame (they never reference the freed BLAS).
    auto retire_payload() {
        return [this](blas_object&& o, std::uint64_t key) {
            blas->retire(o, contract.frame(), *ring);
            retained.on_gone(key, contract.frame());
        };
    }

    // After a removal of h (invalid: nothing was removed): cancels its queued build, forgets its pending refit and
    // compaction, counts it. Returns whether h was valid.
    bool forget(blas_handle h) {
        if (!h.valid()) return false;
        queue.cancel(h);
        pump.forget(h);
        stats.blas_removed++;
        return true;
    }

    typename pump_type::parts pump_parts() {
        return {.d = *d,
                .cache = cache,
                .queue = queue,
                .blas = *blas,
                .refit_blas = refit_blas ? &*refit_blas : nullptr,
                .budgets = *budgets,
                .ring = *ring,
                .stats = stats,
                .frame = contract.frame(),
                .completed = contract.completed(),
                .compaction = info.compaction,
                .debug_names = d->SetDebugUtilsObjectNameEXT != nullptr};
    }

    // Packs dc into slot's instance segment and fills rep's pack counts. Sized by the packed count, which
    // coalescing makes smaller than the object count: packs into the capacity the ring has; only when the unique
    // records overflow it, grows the ring to what the packer says is required and packs again (counting afresh).
    // Meshes are requested at visible_priority. Errors: the ring's (growth, maxInstanceCount) and the packer's.
    template <class DrawContext>
    result<void> pack_draw_list(const frame_slot& slot, const DrawContext& dc, tlas_report& rep) {
        const std::size_t objects = draw_access<DrawContext>::object_count(dc); // unsized (filtered) ranges are counted
        auto view = tlas->instances(slot, static_cast<std::uint32_t>(std::min<std::size_t>(objects, tlas->instance_capacity())));
        if (!view) return std::move(view).error();
        visible_mesh_lookup<memoizes_v<DrawContext>, visible_request> lookup{visible_request{this}, rep};
        auto packed = packer.pack(dc, view->template as<instance_record>(), lookup);
        if (!packed && packer.stats().overflow != 0) {
            const std::size_t required = packer.stats().required;
            if (required > std::numeric_limits<std::uint32_t>::max())
                return make_error(errc::capacity_exceeded, "build_tlas: " + std::to_string(required) + " instances");
            view = tlas->instances(slot, static_cast<std::uint32_t>(required)); // checks maxInstanceCount
            if (!view) return std::move(view).error();
            rep = tlas_report{};
            lookup.restart();
            packed = packer.pack(dc, view->template as<instance_record>(), lookup);
        }
        if (!packed) return std::move(packed).error();
        rep.pack = *packed;
        if (rep.pack.rejected != 0) rep.first_rejection = packer.first_rejection();
        return {};
    }

private:
    // build_tlas's request: the mesh is on screen (visible_priority).
    struct visible_request {
        manager_state* s;
        template <class MeshRef>
        result<blas_lookup> operator()(const MeshRef& mesh) const {
            return s->request(mesh, s->info.visible_priority);
        }
    };
};

} // namespace rtas::vk::detail

#endif // RTAS_VULKAN_MANAGER_STATE_HPP
