#ifndef RTAS_VULKAN_RETAINED_PATH_HPP
#define RTAS_VULKAN_RETAINED_PATH_HPP

// Internal: the manager's retained path (rtas/vulkan/manager.hpp's instances() and build_tlas_retained()): the
// retained TLAS, created on first use, and the glue between its instance set and the BLAS cache:
//   add()       after the manager requested the mesh: the set learns the mesh's state, takes the placement, and the
//               cache entry is pinned (out of the policy's reach) while the mesh has instances
//   remove()    the last instance of a mesh unpins its entry, as used in that frame
//   on_ready()  a BLAS became ready or moved (built, compacted, rebuilt by a refit; refit in place): its mesh's
//               instances follow. O(instances of the mesh)
//   on_gone()   a BLAS was evicted, removed or abandoned: its mesh's instances become holes that frame
//   before_record()  the frame's TLAS is about to be recorded: a rebuild is forced when a BLAS the last built TLAS
//               references was retired in an earlier frame (see below)
// The set is keyed by the cache key. Not thread-safe (the manager's render thread).

#include <algorithm>
#include <cstdint>
#include <optional>
#include <string>
#include <utility>

#include "rtas/blas_cache.hpp"
#include "rtas/instance_set.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/manager_types.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/retained_tlas.hpp"

namespace rtas::vk::detail {

template <class Cache, allocator Allocator>
class retained_path {
public:
    using tlas_type = basic_retained_tlas<Allocator>;
    using set_type = basic_instance_set<std::uint64_t>;

    // The retained TLAS and its set; null before the first use.
    tlas_type* tlas() noexcept { return t_ ? &*t_ : nullptr; }
    const tlas_type* tlas() const noexcept { return t_ ? &*t_ : nullptr; }
    set_type* set() noexcept { return t_ ? &t_->instances() : nullptr; }
    const set_type* set() const noexcept { return t_ ? &t_->instances() : nullptr; }

    // Creates the retained TLAS on first use: manager_create_info's frames_in_flight, tlas options and retained set
    // (retained.initial_capacity, when not 0, replaces tlas.initial_instance_capacity). Errors: the TLAS's.
    result<void> ensure(const dispatch& d, Allocator& alloc, const manager_create_info& info) {
        if (t_) return {};
        retained_tlas_create_info ci{info.frames_in_flight, info.tlas, info.retained};
        if (info.retained.initial_capacity != 0) ci.options.initial_instance_capacity = info.retained.initial_capacity;
        auto r = tlas_type::create(d, alloc, ci);
        if (!r) return std::move(r).error();
        t_.emplace(std::move(*r));
        return {};
    }

    // A placement of the mesh `look` answers (the manager's request, after ensure()); `bounds`: the mesh's box
    // (mesh_traits::bounds; empty: unknown). Errors: the set's.
    result<instance_handle> add(Cache& cache, const blas_lookup& look, const aabb& bounds, const transform3x4& transform,
                                const instance_fields& fields) {
        const std::uint64_t key = cache.get(look.handle)->key;
        set_type& s = t_->instances();
        // The set learns the mesh's state with the add (its events reach the set only while it has instances); a
        // failed add leaves no mesh entry behind.
        auto h = s.add(basic_placement<std::uint64_t>{key, transform, fields},
                       instance_mesh_state{look.ready() ? look.device_address : 0, bounds});
        if (!h) return h;
        (void)cache.pin(look.handle);
        return h;
    }

    // Removes instance h in `frame`. Errors: errc::stale_handle.
    result<void> remove(Cache& cache, instance_handle h, std::uint64_t frame) {
        if (!t_) return stale("remove");
        set_type& s = t_->instances();
        auto p = s.get(h);
        if (!p) return std::move(p).error();
        if (auto r = s.remove(h); !r) return r;
        if (s.mesh_instances(p->mesh) == 0)
            if (const blas_handle bh = cache.find(p->mesh); bh.valid()) (void)cache.unpin(bh, frame);
        return {};
    }

    // Removes every instance of the mesh under `key` in `frame` and unpins its BLAS; returns how many.
    std::size_t remove_mesh(Cache& cache, std::uint64_t key, std::uint64_t frame) {
        if (!t_) return 0;
        const std::size_t n = t_->instances().remove_mesh(key);
        if (n != 0)
            if (const blas_handle bh = cache.find(key); bh.valid()) (void)cache.unpin(bh, frame);
        return n;
    }

    // In `frame`: the BLAS of h is ready at its address (refit_in_place: the address is the one the set has).
    void on_ready(Cache& cache, blas_handle h, bool refit_in_place, std::uint64_t frame) {
        if (!t_) return;
        const auto* e = cache.get(h);
        if (e == nullptr || !is_ready(e->state)) return;
        set_type& s = t_->instances();
        if (s.mesh_instances(e->key) == 0) return;
        if (!refit_in_place && s.mesh_ready(e->key)) note_retired(frame); // a new address: the old one was retired
        (void)s.on_blas_ready(e->key, e->device_address);
        if (refit_in_place) s.on_blas_refit(e->key);
        (void)cache.pin(h);
    }
    // In `frame`: the BLAS of `key` was retired (with `frame`).
    void on_gone(std::uint64_t key, std::uint64_t frame) {
        if (!t_) return;
        set_type& s = t_->instances();
        if (s.mesh_ready(key) && s.mesh_instances(key) != 0) note_retired(frame);
        s.on_blas_gone(key);
    }

    // Before the TLAS of `frame` is recorded. An update reads its source, the last built TLAS, and with it the BLAS
    // its instances name, which must stay valid while the update runs (the rule the device path keeps too). A BLAS
    // retired in this frame lives until this frame completes; one retired in an earlier frame (a mesh removed
    // after the last build was recorded, or a compaction in a frame that was abandoned or built no retained TLAS)
    // may be destroyed before or while this frame's update runs, so the set rebuilds instead.
    // The note stays until recorded(): a record that fails (growth out of memory, capacity, a flush) leaves
    // the next frame's TLAS reading the same old source, so that frame must rebuild too.
    void before_record(std::uint64_t frame) noexcept {
        if (t_ && retired_frame_ < frame) t_->instances().request_rebuild();
    }
    // After the TLAS of a frame was recorded (built, updated, or nothing to do): its source no longer matters.
    void recorded() noexcept { retired_frame_ = no_frame; }

    void abandon(std::uint64_t frame) noexcept {
        if (t_) t_->abandon(frame);
    }
    // Destroys the retained TLAS (shutdown: the device is idle).
    void reset() { t_.reset(); }

    // errc::stale_handle for instances().<what>: no set, so no handle is live.
    static error stale(const char* what) {
        return make_error(errc::stale_handle, std::string("instances().") + what + ": stale instance handle");
    }

private:
    static constexpr std::uint64_t no_frame = ~std::uint64_t{0};
    void note_retired(std::uint64_t frame) noexcept { retired_frame_ = std::min(retired_frame_, frame); }

    std::optional<tlas_type> t_;
    std::uint64_t retired_frame_ = no_frame; // earliest frame a BLAS of a mesh with instances was retired in, since
                                             // the last recorded()
};

} // namespace rtas::vk::detail

#endif // RTAS_VULKAN_RETAINED_PATH_HPP
