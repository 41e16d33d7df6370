#ifndef RTAS_VULKAN_BLAS_PUMP_HPP
#define RTAS_VULKAN_BLAS_PUMP_HPP

// Internal: the manager's BLAS work per frame (rtas/vulkan/manager.hpp's pump(), mark_deformed() and
// abandon_frame()), between the cache and build queue (what is wanted) and the BLAS builder (what is recorded):
//   record()        compaction copies of BLAS whose compacted size is known (polled, never waited on), refits of
//                   meshes marked deformed, then one batched build of the next slice of the queue within the budget;
//                   every result goes back to the cache (built, compacted, refit, failed or re-queued) and to
//                   `notify` (the retained instance set follows BLAS that became ready or moved)
//   mark_deformed() validates a deformable mesh's new surfaces and queues its refit (one per BLAS per frame)
//   abandon()       every BLAS this frame wrote goes back to queued, its structure retired unused
// Holds the pending refits and compactions and the frame's written BLAS, and reuses its scratch vectors (no steady-
// state allocation). Plain data; not thread-safe (the manager's render thread).

#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/blas_cache.hpp"
#include "rtas/build_queue.hpp"
#include "rtas/deferred_delete.hpp"
#include "rtas/mesh_capture.hpp"
#include "rtas/result.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/async_builds.hpp"
#include "rtas/vulkan/blas_builder.hpp"
#include "rtas/vulkan/device_budgets.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/manager_types.hpp"
#include "rtas/vulkan/memory.hpp"

namespace rtas::vk::detail {

// e, its message prefixed with the name of h's mesh ("mesh 800: ...").
template <class Cache>
error about_mesh(const Cache& cache, blas_handle h, error e) {
    if (const auto* entry = cache.get(h)) e.message = entry->name() + ": " + e.message;
    return e;
}

template <class Cache, allocator Allocator>
class blas_pump {
public:
    using ring_type = basic_deferred_delete<garbage, garbage_deleter<Allocator>>;

    // The manager's parts one call works on, and the frame it works in.
    struct parts {
        const dispatch& d;
        Cache& cache;
        build_queue& queue;
        basic_blas_builder<Allocator>& blas;
        basic_blas_builder<Allocator>* refit_blas; // async builds: refits' own scratch (else null: blas's)
        device_budgets& budgets;                   // timestamps per phase, the slice, compaction advice, ownership
        ring_type& ring;
        manager_stats& stats;
        std::uint64_t frame = 0;
        std::uint64_t completed = 0;
        bool compaction = true;  // build static meshes with ALLOW_COMPACTION
        bool debug_names = false; // name each BLAS "rtas blas <mesh name>"
    };

    // Records this frame's BLAS work into cmd (the header comment), counting it into `rep` and p.stats. `notify(h,
    // refit_in_place)` hears of each BLAS that became ready or moved.
    // New builds go into build_cmd (the same as cmd on one queue; rtas/vulkan/async_builds.hpp otherwise), each phase
    // between the device budgets' timestamps, the builds' slice cut to the GPU-time budget.
    template <class Notify>
    void record(VkCommandBuffer build_cmd, VkCommandBuffer cmd, const build_budget& budget, const parts& p,
                pump_report& rep, Notify&& notify) {
        device_budgets& db = p.budgets;
        db.start_pump();
        if (!compacting_.empty()) db.begin_phase(cmd, p.frame, work_kind::compaction);
        record_compactions(cmd, p, rep, notify);
        db.end_phase(cmd, p.frame, work_kind::compaction, rep.compaction.recorded, double(rep.compaction.bytes_before));
        db.on_compactions(rep.compaction);
        if (refit_count_ != 0) db.begin_phase(cmd, p.frame, work_kind::refit);
        record_refits(cmd, p, rep, notify);
        db.end_phase(cmd, p.frame, work_kind::refit, rep.refit, double(rep.refit_triangles));
        if (!p.queue.empty()) db.begin_phase(build_cmd, p.frame, work_kind::build);
        record_builds(build_cmd, db.slice_budget(budget), p, rep, notify);
        db.end_phase(build_cmd, p.frame, work_kind::build, rep.built, double(rep.triangles));
        if (db.async().transfers() && !built_storage_.empty()) { // queue-family ownership of the new BLAS
            record_ownership_transfer(p.d, build_cmd, built_storage_, db.async(), true, barriers_);
            record_ownership_transfer(p.d, cmd, built_storage_, db.async(), false, barriers_);
        }
        if (!written_.empty()) last_write_frame_ = p.frame;
    }

    // manager::mark_deformed after its frame check (its contract).
    template <class Mesh>
    result<void> mark_deformed(const parts& p, const Mesh& mesh) {
        using A = mesh_access<Mesh>;
        const blas_handle h = p.cache.find(A::key(mesh));
        if (!h.valid()) return make_error(errc::not_found, "mark_deformed: mesh " + std::to_string(A::key(mesh)) +
                                                               " has no BLAS");
        const auto* e = p.cache.get(h);
        if (!e->deformable)
            return make_error(errc::update_not_allowed, "mark_deformed: mesh " + std::to_string(A::key(mesh)) +
                                                            " is not deformable (mesh_traits::deformable)");
        if (e->state == blas_state::failed)
            return make_error(errc::invalid_argument, "mark_deformed: mesh " + std::to_string(A::key(mesh)) +
                                                          " failed to build (remove it and request it again)");
        const std::size_t n = A::surface_count(mesh);
        // The new surfaces pass the same rules as at request time, here and now, not three builds later; a refit
        // keeps the BLAS's topology (the VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03758 .. -primitiveCount-03769
        // family: same geometry count, types, flags, counts, formats, index types).
        deformed_.clear();
        for (std::size_t i = 0; i < n; ++i) deformed_.push_back(A::surface(mesh, i));
        if (auto v = p.cache.validator().check(deformed_, "mark_deformed"); !v)
            return about_mesh(p.cache, h, std::move(v).error());
        if (e->state == blas_state::queued) // not built yet: its build reads the current surfaces (and buffers)
            return p.cache.set_surfaces(h, mesh);
        if (rtas::detail::geometry_hash(mesh, /*deformable=*/true) != e->geometry_hash)
            return about_mesh(p.cache, h,
                              make_error(errc::update_not_allowed,
                                         "mark_deformed: surface count or topology changed (triangle or vertex "
                                         "counts, format, index type, opacity); a refit cannot follow: remove the "
                                         "mesh and request it again"));
        if (!is_ready(e->state)) return {}; // building this frame: the next mark_deformed refits it
        // Once per frame per BLAS: a second mark replaces the first (one build call may not write a BLAS twice).
        refit* r = nullptr;
        for (std::size_t i = 0; i < refit_count_ && r == nullptr; ++i)
            if (refits_[i].handle == h) r = &refits_[i];
        if (r == nullptr) {
            if (refit_count_ == refits_.size()) refits_.emplace_back();
            r = &refits_[refit_count_++];
            r->handle = h;
        }
        r->surfaces.assign(deformed_.begin(), deformed_.end());
        return {};
    }

    // Undoes what this frame recorded (manager::abandon_frame): every BLAS it built, refit or compacted goes back
    // to queued (its structure to `retire`, unused) and into the queue again.
    template <class Retire>
    void abandon(const parts& p, Retire&& retire) {
        for (const written_blas& w : written_) {
            std::erase(compacting_, w.handle);
            if (!p.cache.mark_unbuilt(w.handle, retire)) continue; // removed, evicted or failed meanwhile
            if (w.surface_count != 0)
                (void)p.cache.set_surfaces(w.handle, std::span<const surface_desc>(written_surfaces_)
                                                         .subspan(w.first_surface, w.surface_count));
            const auto* e = p.cache.get(w.handle);
            p.queue.push(build_job{w.handle, e->triangle_estimate, e->byte_estimate, 0, 0, p.frame}, p.frame);
        }
        begin_frame();
    }

    // A new frame: nothing written yet.
    void begin_frame() noexcept {
        written_.clear();
        written_surfaces_.clear();
    }
    // h was removed: its pending refit and compaction are dropped.
    void forget(blas_handle h) {
        for (std::size_t i = 0; i < refit_count_; ++i)
            if (refits_[i].handle == h) refits_[i].handle = blas_handle{};
        std::erase(compacting_, h);
    }
    // Shutdown: nothing pending.
    void clear() noexcept {
        refit_count_ = 0;
        compacting_.clear();
        begin_frame();
    }

    // BLAS whose compaction query or copy is still to come.
    std::size_t compactions_pending() const noexcept { return compacting_.size(); }
    // Refits marked (mark_deformed) and not recorded yet; removed meshes' slots included until the next record().
    std::size_t refits_pending() const noexcept {
        std::size_t n = 0;
        for (std::size_t i = 0; i < refit_count_; ++i) n += refits_[i].handle.valid();
        return n;
    }

    // The newest frame whose record() wrote a BLAS (built, refit, compacted); 0 before any.
    std::uint64_t last_write_frame() const noexcept { return last_write_frame_; }

private:
    struct refit {
        blas_handle handle{};
        std::vector<surface_desc> surfaces;
    };
    // A BLAS this frame wrote (build, refit, compaction): what abandon() undoes. Refits keep their surfaces
    // (written_surfaces_[first_surface, + surface_count)) for the rebuild.
    struct written_blas {
        blas_handle handle{};
        std::uint32_t first_surface = 0;
        std::uint32_t surface_count = 0;
    };

    static void note_error(pump_report& rep, const error& e) {
        if (!rep.first_error) rep.first_error = e;
    }
    // Notes a BLAS this frame wrote, for abandon (surfaces: a refit's, kept for the rebuild).
    void note_written(blas_handle h, std::span<const surface_desc> surfaces = {}) {
        written_.push_back({h, static_cast<std::uint32_t>(written_surfaces_.size()),
                            static_cast<std::uint32_t>(surfaces.size())});
        written_surfaces_.insert(written_surfaces_.end(), surfaces.begin(), surfaces.end());
    }

    template <class Notify>
    void record_compactions(VkCommandBuffer cmd, const parts& p, pump_report& rep, Notify& notify) {
        if (compacting_.empty()) return;
        compact_objects_.clear();
        for (blas_handle h : compacting_) compact_objects_.push_back(p.cache.payload(h)); // null if stale: ignored
        rep.compaction = p.blas.record_compactions(cmd, compact_objects_, p.frame, p.completed, p.ring);
        if (rep.compaction.failed != 0) // before compacting_ is compacted below: the index is into it
            note_error(rep, about_mesh(p.cache, compacting_[rep.compaction.last_error_object], rep.compaction.last_error));
        // Swapped in place: tell the cache the new address; drop entries whose query is done (compacted or not).
        std::size_t keep = 0;
        for (std::size_t i = 0; i < compacting_.size(); ++i) {
            blas_object* o = compact_objects_[i];
            if (o == nullptr) continue;
            if (o->compaction_query >= 0) {
                compacting_[keep++] = compacting_[i];
                continue;
            }
            if (o->compacted && o->built_frame == p.frame) {
                if (auto r = p.cache.mark_compacted(compacting_[i], o->address, o->size); !r) note_error(rep, r.error());
                notify(compacting_[i], false);
                note_written(compacting_[i]);
                p.stats.blas_compacted++;
            }
        }
        compacting_.resize(keep);
    }

    template <class Notify>
    void record_refits(VkCommandBuffer cmd, const parts& p, pump_report& rep, Notify& notify) {
        if (refit_count_ == 0) return;
        refit_inputs_.clear();
        refit_handles_.clear();
        refit_slots_.clear();
        for (std::size_t i = 0; i < refit_count_; ++i) {
            blas_object* o = p.cache.payload(refits_[i].handle); // null once removed or evicted: skipped
            if (o == nullptr) continue;
            refit_inputs_.push_back({o, refits_[i].surfaces});
            refit_handles_.push_back(refits_[i].handle);
            refit_slots_.push_back(i);
        }
        refit_count_ = 0;
        if (refit_inputs_.empty()) return;
        auto& builder = p.refit_blas != nullptr ? *p.refit_blas : p.blas; // async builds: refits' own scratch
        std::vector<result<blas_refit_outcome>>& results = refit_results_;
        results.clear();
        builder.record_refits(cmd, refit_inputs_, p.frame, p.ring, results);
        for (std::size_t i = 0; i < results.size(); ++i) {
            if (!results[i]) {
                ++rep.refit_failed;
                note_error(rep, about_mesh(p.cache, refit_handles_[i], results[i].error()));
                // Out of memory passes: the refit stays pending for the next pump, as marked (ascending slots, so
                // the swap never overwrites a refit still to be kept). Other failures drop it: the BLAS keeps its
                // last geometry until the next mark_deformed.
                if (failure_kind_of(results[i].error().code) == failure_kind::transient) {
                    ++rep.refit_retried;
                    std::swap(refits_[refit_count_++], refits_[refit_slots_[i]]);
                }
                continue;
            }
            const blas_object* o = refit_inputs_[i].object;
            if (auto r = p.cache.set_address(refit_handles_[i], o->address, o->size); !r) note_error(rep, r.error());
            notify(refit_handles_[i], true);
            note_written(refit_handles_[i], refit_inputs_[i].surfaces);
            ++rep.refit;
            for (const surface_desc& sd : refit_inputs_[i].surfaces) rep.refit_triangles += sd.triangle_count;
        }
        p.stats.blas_refit += rep.refit;
    }

    template <class Notify>
    void record_builds(VkCommandBuffer cmd, const build_budget& budget, const parts& p, pump_report& rep,
                       Notify& notify) {
        built_storage_.clear();
        if (p.queue.empty()) return;
        auto slice = p.queue.next_slice(budget, p.frame, [&p](blas_handle h) { return p.cache.wants_build(h); });
        if (slice.empty()) return;
        slice_.assign(slice.begin(), slice.end());
        build_inputs_.clear();
        build_names_.clear();
        build_names_.reserve(slice_.size()); // never reallocates below: the inputs' name views stay valid
        for (const build_job& j : slice_) {
            const auto* e = p.cache.get(j.handle);
            (void)p.cache.mark_building(j.handle);
            blas_build_input in;
            in.surfaces = e->surfaces;
            in.allow_update = e->deformable;
            in.prefer_fast_build = e->deformable;
            in.allow_compaction = p.compaction && !e->deformable && p.budgets.want_compaction();
            if (p.debug_names)
                in.name = build_names_.emplace_back("rtas blas " + (e->debug_name.empty() ? e->name() : e->debug_name));
            build_inputs_.push_back(in);
        }
        std::vector<result<blas_object>>& results = build_results_;
        results.clear(); // the objects of the last slice went to the cache (or were retired)
        p.blas.record_builds(cmd, build_inputs_, p.frame, p.ring, results);
        for (std::size_t i = 0; i < results.size(); ++i) {
            const build_job& j = slice_[i];
            if (results[i]) {
                blas_object& o = results[i].value();
                const VkDeviceAddress address = o.address;
                const VkDeviceSize size = o.size;
                const bool compacts = o.compaction_query >= 0;
                if (p.budgets.async().transfers()) built_storage_.push_back(o.storage);
                if (auto r = p.cache.mark_built(j.handle, std::move(o), address, size); !r) {
                    note_error(rep, about_mesh(p.cache, j.handle, r.error()));
                    p.blas.retire(results[i].value(), p.frame, p.ring);
                    continue;
                }
                if (compacts) compacting_.push_back(j.handle);
                notify(j.handle, false);
                note_written(j.handle);
                ++rep.built;
                rep.triangles += j.triangles;
                continue;
            }
            error failure = about_mesh(p.cache, j.handle, results[i].error());
            note_error(rep, failure);
            ++rep.failed;
            (void)p.cache.mark_queued(j.handle);
            // Out of memory backs off and retries in smaller slices; bad input gives up at once (failure_kind_of).
            const failure_result fr = p.queue.report_failure(j, p.frame, failure_kind_of(results[i].code()));
            rep.backed_off += fr == failure_result::backed_off;
            if (fr == failure_result::gave_up) {
                (void)p.cache.mark_building(j.handle);
                (void)p.cache.mark_failed(j.handle, std::move(failure));
                ++rep.gave_up;
            }
        }
        p.stats.blas_built += rep.built;
        p.stats.blas_failed += rep.failed;
    }

    std::vector<allocation> built_storage_;     // async builds across families: storage of this pump's new BLAS
    std::vector<VkBufferMemoryBarrier> barriers_; // their release and acquire
    std::vector<blas_handle> compacting_;       // built with a compaction query, not compacted (or given up) yet
    std::vector<blas_object*> compact_objects_;
    std::vector<refit> refits_;                 // the first refit_count_ are pending; the rest keep their storage
    std::size_t refit_count_ = 0;
    std::vector<blas_refit_input> refit_inputs_;
    std::vector<blas_handle> refit_handles_;
    std::vector<std::size_t> refit_slots_;      // per refit input, its index in refits_
    std::vector<result<blas_refit_outcome>> refit_results_; // kept for its capacity: no allocation per frame
    std::vector<surface_desc> deformed_;
    std::vector<build_job> slice_;
    std::vector<blas_build_input> build_inputs_;
    std::vector<result<blas_object>> build_results_; // kept for its capacity: no allocation per slice
    std::vector<std::string> build_names_;      // debug names the build inputs view
    std::vector<written_blas> written_;         // BLAS this frame wrote (abandon)
    std::vector<surface_desc> written_surfaces_;
    std::uint64_t last_write_frame_ = 0;
};

} // namespace rtas::vk::detail

#endif // RTAS_VULKAN_BLAS_PUMP_HPP
