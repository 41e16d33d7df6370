#ifndef RTAS_VULKAN_MANAGER_HPP
#define RTAS_VULKAN_MANAGER_HPP

// The seed's RayTracingManager, done right: a BLAS cache per mesh, a build queue sliced across frames, non-blocking
// compaction and refit, a TLAS packed every frame from the engine's own draw context, and a deferred-delete ring
// that honours every frame in flight. Assembled from the generic core (blas_cache, build_queue, tlas_packer,
// deferred_delete) and the Vulkan pieces (block_allocator, blas_builder, tlas_builder).
//
// A frame, on the render thread (frames count from 1; completed = frame - frames_in_flight, or 0 while none is):
//   ctx.wait_fence(completed);                          // the engine's own fence wait
//   rt.begin_frame(frame, completed);                   // destroys what completed frames retired; cache policy
//   rt.request(mesh);                                   // optional: ask ahead; answers "not ready" on a miss
//   rt.pump(cmd);                                       // compactions, refits, the next slice of BLAS builds
//   rt.build_tlas(cmd, draw_context);                   // pack instances (skipping not-ready meshes), build or
//                                                       // update, barrier for this frame's ray-query readers
//   rt.write_descriptor(frame_set, 1);                  // the seed binds it at set 0, binding 1
//   ... record the passes that trace, submit with the engine's own fence ...
//   rt.remove(mesh) / rt.remove_by_buffer(buffer)       // before the engine frees geometry; its buffers may be
//                                                       // destroyed once the current frame() has completed
// The order is checked (errc::out_of_order): pump before build_tlas, one build_tlas per frame, nothing before
// begin_frame or after shutdown. The frame contract (rtas/frame.hpp) hands the TLAS a per-frame slot only once the
// frame that used it last has completed (errc::slot_in_use otherwise: more frames in flight than frames_in_flight).
// A frame whose command buffer the engine drops instead of submitting (resize, minimise) is undone with
// abandon_frame(); never submit a command buffer after abandoning its frame.
//
// Never submits, never waits on a fence, never idles a queue (seed defect 1). All commands go into the engine's
// command buffer, which must be submitted to one queue in frame order. Shut down after the engine's own idle
// wait with shutdown() (the destructor does the same, assuming the device is idle by then).
//
// Generic over mesh and draw-context types: request/remove/build_tlas are templates checked by rtas::mesh_type and
// rtas::draw_context_type. Meshes are identified by their key (mesh_traits::key) or, for meshes without one, by
// shared_ptr ownership (a new mesh at a freed mesh's address never gets the old BLAS: seed defect 7). Not
// thread-safe: one render thread.

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/blas_cache.hpp"
#include "rtas/build_queue.hpp"
#include "rtas/config.hpp"
#include "rtas/deferred_delete.hpp"
#include "rtas/detail/hash.hpp"
#include "rtas/frame.hpp"
#include "rtas/result.hpp"
#include "rtas/tlas_packer.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/blas_builder.hpp"
#include "rtas/vulkan/descriptors.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/tlas_builder.hpp"

namespace rtas::vk {

// Everything the manager is made of, each with its own documented defaults.
struct manager_create_info {
    // Frames the engine has in flight; the TLAS builder keeps one TLAS and instance buffer per frame in flight.
    std::uint32_t frames_in_flight = default_frames_in_flight;
    // The default per-pump() budget. The seed built one mesh per frame; rtas budgets by triangles and bytes too,
    // so one huge mesh cannot hitch more than the budget allows (a job larger than the budget still goes alone).
    build_budget budget{.max_builds = 64, .max_triangles = 1u << 20, .max_bytes = 128ull << 20};
    // Build static meshes with ALLOW_COMPACTION and compact them a few frames later without waiting.
    bool compaction = true;
    // Priority of a mesh requested by build_tlas (it is on screen) against one requested ahead by request().
    std::uint32_t visible_priority = 1;
    blas_cache_create_info cache{};
    // Retries: out of memory backs off and retries in smaller slices, bad input fails at once, other errors get
    // max_attempts (backoff_frames, max_backoff_frames, max_transient_failures: see build_queue_create_info).
    build_queue_create_info queue{};
    blas_builder_create_info blas{};
    tlas_builder_create_info tlas{};      // frames_in_flight is taken from above
    // Morton order is on: lavapipe's builder keeps input order and traces unordered instances 600-1000x slower.
    tlas_packer_create_info packer{.coalesce = true, .spatial_order = true};
    block_allocator_create_info memory{}; // used when the manager owns its allocator
    deferred_delete_create_info deletes{};
};

// What one pump() recorded.
struct pump_report {
    std::uint32_t built = 0;            // BLAS builds recorded (one vkCmdBuildAccelerationStructuresKHR)
    std::uint32_t failed = 0;           // builds that failed this frame (re-queued, backed off, or given up)
    std::uint32_t backed_off = 0;       // of which out of memory: retried after a backoff (queue.backoff_frames)
    std::uint32_t gave_up = 0;          // of which the queue gave up on (entry marked failed)
    std::uint32_t refit = 0;            // deformable BLAS refit (MODE_UPDATE) or rebuilt
    std::uint64_t triangles = 0;        // triangles of the builds recorded
    blas_compaction_report compaction{}; // compaction copies recorded this frame
    std::optional<error> first_error;   // the first failure's error, if any
};

// What one build_tlas() recorded.
struct tlas_report {
    VkAccelerationStructureKHR tlas = VK_NULL_HANDLE;
    VkDeviceAddress address = 0;
    bool updated = false;               // refit of the previous frame's TLAS rather than a full build
    pack_stats pack{};                  // written, coalesced, skipped_not_ready, rejected, ...
    std::uint32_t bad_meshes = 0;       // objects whose mesh the cache rejected (invalid geometry)
    std::uint32_t failed_meshes = 0;    // objects whose BLAS build was given up on (remove and request again)
    std::optional<error> first_error;   // the first bad mesh's error (invalid geometry)
    std::optional<error> first_rejection; // the first rejected object's error (bad transform or field)
};

// Counters over the manager's lifetime.
struct manager_stats {
    std::uint64_t frames = 0;
    std::uint64_t blas_built = 0;
    std::uint64_t blas_failed = 0;
    std::uint64_t blas_refit = 0;
    std::uint64_t blas_compacted = 0;
    std::uint64_t blas_removed = 0;
    std::uint64_t blas_evicted = 0;
    std::uint64_t objects_destroyed = 0; // garbage destroyed by the deferred-delete ring
    std::uint64_t tlas_builds = 0;
    std::uint64_t tlas_updates = 0;
};

// basic_manager<Policy, Allocator>: see the header comment. Policy is a blas_cache_policy (keep_all_policy: the
// seed's; lru_policy: evict under a byte budget). Allocator satisfies rtas::vk::allocator; with the default
// block_allocator the manager owns one, otherwise pass the engine's (it must outlive the manager).
template <blas_cache_policy Policy = keep_all_policy, allocator Allocator = block_allocator>
class basic_manager {
public:
    using cache_type = basic_blas_cache<blas_object, Policy>;
    using ring_type = basic_deferred_delete<garbage, garbage_deleter<Allocator>>;

    // Creates the manager on a device that has the extensions and features of rtas::vk::query_features. `d` must
    // outlive the manager. With external_allocator null the manager creates and owns an Allocator (only for
    // Allocator types with a create(const dispatch&, create_info) factory, such as block_allocator).
    static result<std::unique_ptr<basic_manager>> create(const dispatch& d, const manager_create_info& info = {},
                                                         Allocator* external_allocator = nullptr,
                                                         Policy policy = Policy{}) {
        if (info.frames_in_flight == 0)
            return make_error(errc::invalid_argument, "manager: frames_in_flight must be at least 1");
        if (info.queue.max_attempts == 0)
            return make_error(errc::invalid_argument, "manager: queue.max_attempts must be at least 1");
        std::unique_ptr<basic_manager> m(new basic_manager(d, info, std::move(policy)));
        if (external_allocator != nullptr) {
            m->alloc_ = external_allocator;
        } else {
            if constexpr (requires { Allocator::create(d, info.memory); }) {
                auto a = Allocator::create(d, info.memory);
                if (!a) return std::move(a).error();
                m->owned_alloc_.emplace(std::move(*a));
                m->alloc_ = &*m->owned_alloc_;
            } else {
                return make_error(errc::invalid_argument, "manager: this Allocator type needs external_allocator");
            }
        }
        m->ring_.emplace(info.deletes, garbage_deleter<Allocator>{&d, m->alloc_});
        auto b = basic_blas_builder<Allocator>::create(d, *m->alloc_, info.blas);
        if (!b) return std::move(b).error();
        m->blas_.emplace(std::move(*b));
        m->cache_.set_surface_limits(m->blas_->validator().limits()); // reject at request() what the builder would
        tlas_builder_create_info ti = info.tlas;
        ti.frames_in_flight = info.frames_in_flight;
        auto t = basic_tlas_builder<Allocator>::create(d, *m->alloc_, ti);
        if (!t) return std::move(t).error();
        m->tlas_.emplace(std::move(*t));
        return m;
    }

    basic_manager(const basic_manager&) = delete;
    basic_manager& operator=(const basic_manager&) = delete;

    // Destroys everything, assuming the device is idle (call shutdown() after your own vkDeviceWaitIdle).
    ~basic_manager() { shutdown(); }

    // ---- frame ------------------------------------------------------------------------------------------------
    // Starts `frame`. Frames are numbered from 1 and increase (by any step: timeline values work); `completed` is
    // the newest frame whose GPU work is known complete (after the engine's fence wait: frame - frames_in_flight),
    // 0 while none has; it never decreases. Everything retired at or before `completed` is destroyed now. Runs the
    // cache policy (evictions go through the ring). tlas() answers none until this frame's build_tlas. Call before
    // any other call of the frame. Errors: errc::out_of_order (frame 0 or not after the previous frame, completed
    // >= frame or decreasing, after shutdown); nothing is destroyed and no frame is current: every per-frame call
    // fails until a begin_frame succeeds.
    result<void> begin_frame(std::uint64_t frame, std::uint64_t completed) {
        if (!ring_) return used_after_shutdown("begin_frame");
        current_tlas_ = VK_NULL_HANDLE;
        if (auto r = contract_.begin(frame, completed); !r) return r;
        written_.clear();
        written_surfaces_.clear();
        stats_.frames++;
        stats_.objects_destroyed += ring_->collect(completed);
        stats_.blas_removed += cache_.collect_expired(retire_payload()); // meshes whose shared_ptr owner died
        stats_.blas_evicted += cache_.begin_frame(frame, completed, retire_payload());
        return {};
    }

    // Abandons the current frame: the engine dropped its command buffer (resize, minimise) and will never submit
    // it. Rolls back what the frame recorded: every BLAS it built, refit or compacted goes back to queued (its
    // structure retired unused) and is built again by a later pump(); the TLAS slot goes back to the frame that
    // used it before, the next TLAS is a full build, and tlas() answers none. Requests, removals and mark_deformed
    // calls of the frame stand (they changed no GPU state). The next begin_frame takes a later frame number; its
    // `completed` may count the abandoned frame as complete once the frames before it are. Errors:
    // errc::out_of_order outside a frame (before begin_frame, twice, after shutdown).
    result<void> abandon_frame() {
        if (!ring_) return used_after_shutdown("abandon_frame");
        if (!contract_.in_frame())
            return make_error(errc::out_of_order, "abandon_frame: no frame is being recorded (call begin_frame first)");
        for (const written_blas& w : written_) {
            std::erase(compacting_, w.handle);
            if (!cache_.mark_unbuilt(w.handle, retire_payload())) continue; // removed, evicted or failed meanwhile
            if (w.surface_count != 0)
                (void)cache_.set_surfaces(w.handle, std::span<const surface_desc>(written_surfaces_)
                                                        .subspan(w.first_surface, w.surface_count));
            const auto* e = cache_.get(w.handle);
            queue_.push(build_job{w.handle, e->triangle_estimate, e->byte_estimate, 0, 0, contract_.frame()}, contract_.frame());
        }
        written_.clear();
        written_surfaces_.clear();
        tlas_->abandon(contract_.frame());
        contract_.abandon();
        current_tlas_ = VK_NULL_HANDLE;
        return {};
    }

    // ---- BLAS ---------------------------------------------------------------------------------------------------
    // The BLAS of `mesh`: ready with its device address, or "not ready" (queued, building) — the seed's contract:
    // skip the instance this frame. A miss captures the mesh's surfaces and queues a build. Errors: the mesh's
    // geometry is invalid (errc::invalid_argument / out_of_range, with a message naming the surface); the cache is
    // unchanged. Accepts const Mesh& / const Mesh* for keyed meshes, std::shared_ptr<Mesh> for any mesh.
    // A mesh still queued gets the higher of its queued priority and `priority` (so a mesh requested ahead and
    // then drawn gets visible_priority). errc::out_of_order outside a frame or after shutdown.
    template <class MeshRef>
    result<blas_lookup> request(const MeshRef& mesh, std::uint32_t priority = 0) {
        if (auto e = frame_call_error("request")) return std::move(*e);
        auto r = cache_.request(mesh, contract_.frame(), retire_payload());
        if (r && r->state == blas_state::queued) // new: queued; already queued: priority raised if higher
            queue_.push(build_job{r->handle, r->triangles, r->bytes, priority, 0, contract_.frame()}, contract_.frame());
        return r;
    }

    // Removes the BLAS of `mesh`. A queued build is cancelled; a built BLAS is destroyed once every frame in flight
    // that may reference it has completed. Returns whether there was an entry. A keyed mesh is read for its key:
    // pass a live mesh, or use remove_key once it is gone. A mesh identified by pointer (no key) is never
    // dereferenced: pass the same pointer the engine used, even after freeing it.
    //
    // The mesh's own buffers are not rtas's: builds recorded this frame or in frames still in flight may read them,
    // so destroy them only once frame() (the current frame at removal) has completed.
    template <class MeshRef>
    bool remove(const MeshRef& mesh) {
        return forget(cache_.remove(mesh, retire_payload()));
    }

    // Removes the BLAS under `key` (mesh_traits::key) without touching any mesh.
    bool remove_key(std::uint64_t key) { return forget(cache_.remove_key(key, retire_payload())); }

    // Removes every BLAS whose mesh uses `buffer` (as listed by mesh_traits buffers), e.g. when the engine retires
    // that vertex buffer: a VkBuffer, or the uint64 value mesh_traits::buffer reports. Queued builds of those meshes
    // are dropped. Returns how many were removed. Builds recorded this frame or in frames still in flight may read
    // the buffer: destroy it only once frame() has completed.
    template <class Buffer>
        requires(std::is_pointer_v<Buffer> || std::is_integral_v<Buffer>)
    std::size_t remove_by_buffer(Buffer buffer) {
        std::uint64_t bits = 0;
        if constexpr (std::is_pointer_v<Buffer>) bits = static_cast<std::uint64_t>(reinterpret_cast<std::uintptr_t>(buffer));
        else bits = static_cast<std::uint64_t>(buffer); // VkBuffer is a uint64_t on 32-bit targets
        const std::size_t n = cache_.remove_by_buffer(bits, retire_payload());
        stats_.blas_removed += n;
        return n; // queue entries of removed handles are dropped by next_slice's liveness check
    }

    // Marks a deformable mesh's vertices as changed this frame: the next pump() refits its BLAS (MODE_UPDATE), with
    // a full rebuild every blas.rebuild_after_updates refits. The mesh's current surfaces are read now (same
    // topology required; a different topology gets errc::update_not_allowed: remove and re-request instead).
    // Errors: not_found (no BLAS), update_not_allowed (not deformable, or a different topology), invalid_argument
    // (its build was given up on: remove it and request it again), out_of_order (outside a frame).
    template <class Mesh>
    result<void> mark_deformed(const Mesh& mesh) {
        using A = mesh_access<Mesh>;
        static_assert(A::keyed, "rtas::manager::mark_deformed: deformable meshes need a key (mesh_traits::key)");
        if (auto err = frame_call_error("mark_deformed")) return std::move(*err);
        const blas_handle h = cache_.find(A::key(mesh));
        if (!h.valid()) return make_error(errc::not_found, "mark_deformed: mesh " + std::to_string(A::key(mesh)) +
                                                               " has no BLAS");
        const auto* e = cache_.get(h);
        if (!e->deformable)
            return make_error(errc::update_not_allowed, "mark_deformed: mesh " + std::to_string(A::key(mesh)) +
                                                            " is not deformable (mesh_traits::deformable)");
        if (e->state == blas_state::failed)
            return make_error(errc::invalid_argument, "mark_deformed: mesh " + std::to_string(A::key(mesh)) +
                                                          " failed to build (remove it and request it again)");
        const std::size_t n = A::surface_count(mesh);
        // The new surfaces pass the same rules as at request time, here and now, not three builds later; a refit
        // keeps the BLAS's topology (VUID-VkAccelerationStructureBuildGeometryInfoKHR-mode-04628 and the -03758..
        // -03769 family: same geometry count, types, flags, counts, formats, index types).
        deformed_.clear();
        for (std::size_t i = 0; i < n; ++i) deformed_.push_back(A::surface(mesh, i));
        if (auto v = cache_.validator().check(deformed_, "mark_deformed"); !v) return about(h, std::move(v).error());
        if (e->state == blas_state::queued) // not built yet: its build reads the current surfaces
            return cache_.set_surfaces(h, deformed_);
        if (rtas::detail::geometry_hash(mesh, /*deformable=*/true) != e->geometry_hash)
            return about(h, make_error(errc::update_not_allowed,
                                       "mark_deformed: surface count or topology changed (triangle or vertex counts, "
                                       "format, index type, opacity); a refit cannot follow: remove the mesh and "
                                       "request it again"));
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

    // Records this frame's BLAS work into cmd: compaction copies of BLAS whose compacted size is known (polled,
    // never waited on), refits of meshes marked deformed, then one batched build of the next slice of the queue
    // within `budget`. Ends with the barrier that makes the results visible to the TLAS build. Call once per
    // frame, before build_tlas: after it (or outside a frame, or after shutdown) nothing is recorded and
    // first_error says errc::out_of_order (BLAS written after the TLAS build would have no barrier to the readers).
    pump_report pump(VkCommandBuffer cmd) { return pump(cmd, info_.budget); }
    pump_report pump(VkCommandBuffer cmd, const build_budget& budget) {
        pump_report rep;
        if (auto e = frame_call_error("pump")) {
            rep.first_error = std::move(*e);
            return rep;
        }
        if (current_tlas_ != VK_NULL_HANDLE) {
            rep.first_error = make_error(errc::out_of_order,
                                         "pump: called after build_tlas in frame " + std::to_string(contract_.frame()) +
                                             ": BLAS written after the TLAS build are not ordered before this "
                                             "frame's ray queries; call pump before build_tlas");
            return rep;
        }
        record_compactions(cmd, rep);
        record_refits(cmd, rep);
        record_builds(cmd, budget, rep);
        return rep;
    }

    // ---- TLAS ---------------------------------------------------------------------------------------------------
    // Packs `dc` into this frame's instance buffer (one instance per mesh placement; objects whose BLAS is not
    // ready are skipped and their mesh is queued), then records the TLAS build — or an update, when the instance
    // count and BLAS set are unchanged — and the barrier for this frame's ray-query readers (tlas.reader_stages).
    // The instance buffer is sized by the packed (coalesced) count. Errors leave the previous TLAS state intact and
    // tlas() answering none for this frame; objects with bad transforms or fields are skipped and counted.
    // errc::out_of_order: a second call in one frame, outside a frame, after shutdown; errc::slot_in_use: the
    // frame found no TLAS slot whose last user completed (more frames in flight than frames_in_flight: the frame
    // stays current, what pump recorded stands); errc::capacity_exceeded: more
    // instances than the device's maxInstanceCount.
    template <class DrawContext>
    result<tlas_report> build_tlas(VkCommandBuffer cmd, const DrawContext& dc) {
        if constexpr (!draw_context_type<DrawContext>) {
            // One readable error for a wrong type (draw_access's static_assert), nothing after it.
            (void)sizeof(draw_access<DrawContext>);
            return make_error(errc::invalid_argument, "not a draw context type");
        } else {
            return build_tlas_impl(cmd, dc);
        }
    }


    // This frame's TLAS, for the descriptor write: VK_NULL_HANDLE until this frame's build_tlas succeeded (also
    // after a failed one, and after abandon_frame), never an older frame's. One TLAS per frame in flight: rewrite
    // the frame's descriptor each frame — the seed binds it at set 0, binding 1.
    VkAccelerationStructureKHR tlas() const noexcept { return current_tlas_; }

    // Writes this frame's TLAS into `set` at `binding`. Errors, nothing written: errc::not_ready when this frame
    // has no TLAS (build_tlas not called yet, or it failed; a null handle needs the nullDescriptor feature).
    result<void> write_descriptor(VkDescriptorSet set, std::uint32_t binding = tlas_binding{}.binding) const {
        if (current_tlas_ == VK_NULL_HANDLE)
            return make_error(errc::not_ready, "write_descriptor: no TLAS in frame " + std::to_string(contract_.frame()) +
                                                   " (build_tlas not called yet, or it failed)");
        return write_tlas_descriptor(*d_, set, current_tlas_, binding);
    }

    // ---- shutdown -----------------------------------------------------------------------------------------------
    // Destroys every BLAS, TLAS, buffer and pending garbage. The engine must have waited for the device to idle.
    // The manager is unusable afterwards. Idempotent.
    void shutdown() {
        if (!ring_) return;
        cache_.clear(retire_payload());
        queue_.clear();
        refit_count_ = 0;
        compacting_.clear();
        written_.clear();
        current_tlas_ = VK_NULL_HANDLE;
        tlas_.reset();
        blas_.reset();
        stats_.objects_destroyed += ring_->flush();
        ring_.reset();
        owned_alloc_.reset();
    }

    // ---- introspection ------------------------------------------------------------------------------------------
    // deletes(), blas_builder(), tlas_builder() and memory() name objects shutdown() destroys: not after it
    // (asserted; is_shut_down() says which). The others stay valid.
    const cache_type& cache() const noexcept { return cache_; }
    const build_queue& queue() const noexcept { return queue_; }
    const ring_type& deletes() const noexcept {
        RTAS_ASSERT(ring_.has_value(), "manager::deletes: after shutdown()");
        return *ring_;
    }
    const manager_stats& stats() const noexcept { return stats_; }
    // Every mesh whose build was given up on (state failed), with the error that ended it. Remove one and request
    // it again to retry. O(cached meshes); allocates the answer.
    std::vector<failed_mesh> failed_meshes() const { return cache_.failed(); }
    const basic_blas_builder<Allocator>& blas_builder() const noexcept {
        RTAS_ASSERT(blas_.has_value(), "manager::blas_builder: after shutdown()");
        return *blas_;
    }
    const basic_tlas_builder<Allocator>& tlas_builder() const noexcept {
        RTAS_ASSERT(tlas_.has_value(), "manager::tlas_builder: after shutdown()");
        return *tlas_;
    }
    Allocator& memory() noexcept {
        RTAS_ASSERT(ring_.has_value(), "manager::memory: after shutdown()");
        return *alloc_;
    }
    bool is_shut_down() const noexcept { return !ring_.has_value(); }
    std::uint64_t frame() const noexcept { return contract_.frame(); }
    std::uint64_t completed_frame() const noexcept { return contract_.completed(); }

    // Vulkan's minimum for maxInstanceCount (2^24). build_tlas checks the packed count against the device's own
    // limit (tlas_builder), not this constant.
    static constexpr std::size_t max_instance_count = std::size_t{1} << 24;

private:
    struct refit {
        blas_handle handle{};
        std::vector<surface_desc> surfaces;
    };
    // A BLAS this frame wrote (build, refit, compaction): what abandon_frame undoes. Refits keep their surfaces
    // (written_surfaces_[first_surface, + surface_count)) for the rebuild.
    struct written_blas {
        blas_handle handle{};
        std::uint32_t first_surface = 0;
        std::uint32_t surface_count = 0;
    };

    basic_manager(const dispatch& d, const manager_create_info& info, Policy policy)
        : d_(&d), info_(info), cache_(info.cache, std::move(policy)), queue_(info.queue), packer_(info.packer),
          contract_(info.frames_in_flight) {}

    template <class DrawContext>
    result<tlas_report> build_tlas_impl(VkCommandBuffer cmd, const DrawContext& dc) {
        if (auto e = frame_call_error("build_tlas")) return std::move(*e);
        if (current_tlas_ != VK_NULL_HANDLE)
            return make_error(errc::out_of_order, "build_tlas: called twice in frame " + std::to_string(contract_.frame()) +
                                                      "; one TLAS per frame: put every render object in one draw "
                                                      "context");
        auto slot = contract_.acquire();
        if (!slot) return std::move(slot).error();
        using D = draw_access<DrawContext>;
        tlas_report rep;
        const std::size_t objects = D::object_count(dc); // unsized (filtered) ranges are counted
        // Sized by the packed count, which coalescing makes smaller than the object count (the seed's one object
        // per surface): pack into the capacity the ring has; only when the unique records overflow it, grow the
        // ring to what the packer says is required and pack again.
        const std::uint32_t first_try = static_cast<std::uint32_t>(
            std::min<std::size_t>(objects, tlas_->instance_capacity()));
        auto view = tlas_->instances(*slot, first_try);
        if (!view) return std::move(view).error();
        // Render objects of one mesh usually come in a row (the seed emits one per surface): the answer for the
        // previous object's mesh is reused while the mesh object is the same. Within this call a mesh address
        // names one mesh (the engine frees nothing while it packs) -- unless draw_traits::mesh returns a mesh by
        // value, whose temporaries may share an address: then every object is looked up.
        using mesh_answer = decltype(D::mesh_of(std::declval<const typename D::object&>()));
        constexpr bool memoize = std::is_lvalue_reference_v<mesh_answer> ||
                                 std::is_pointer_v<std::remove_cvref_t<mesh_answer>> ||
                                 requires(std::remove_cvref_t<mesh_answer> m) { m.get(); };
        const void* last_mesh = nullptr;
        blas_ref last_ref{};
        enum class answer : std::uint8_t { ok, bad, failed } last_answer = answer::ok;
        auto lookup = [&](const auto& mesh) -> blas_ref {
            const void* id = memoize ? mesh_address(mesh) : nullptr;
            if (id != nullptr && id == last_mesh) {
                rep.bad_meshes += last_answer == answer::bad;
                rep.failed_meshes += last_answer == answer::failed;
                return last_ref;
            }
            last_mesh = id;
            last_ref = {};
            auto r = request(mesh, info_.visible_priority);
            if (!r) {
                if (!rep.first_error) rep.first_error = r.error();
                ++rep.bad_meshes;
                last_answer = answer::bad;
                return {};
            }
            last_answer = r->state == blas_state::failed ? answer::failed : answer::ok;
            rep.failed_meshes += last_answer == answer::failed;
            if (r->ready()) last_ref = r->ref();
            return last_ref;
        };
        auto packed = packer_.pack(dc, view->template as<instance_record>(), lookup);
        if (!packed && packer_.stats().overflow != 0) {
            const std::size_t required = packer_.stats().required;
            if (required > std::numeric_limits<std::uint32_t>::max())
                return make_error(errc::capacity_exceeded, "build_tlas: " + std::to_string(required) + " instances");
            view = tlas_->instances(*slot, static_cast<std::uint32_t>(required)); // checks maxInstanceCount
            if (!view) return std::move(view).error();
            rep = tlas_report{}; // the second pass counts again
            last_mesh = nullptr;
            last_ref = {};
            last_answer = answer::ok;
            packed = packer_.pack(dc, view->template as<instance_record>(), lookup);
        }
        if (!packed) return std::move(packed).error();
        rep.pack = *packed;
        if (rep.pack.rejected != 0) rep.first_rejection = packer_.first_rejection();
        // An update needs the same BLAS in the same instance slots as the build it refits: the packer's order key
        // (a Morton reorder or a swapped BLAS forces a rebuild; moved transforms alone do not).
        auto built = tlas_->record(cmd, *slot, static_cast<std::uint32_t>(rep.pack.written), rep.pack.order_key,
                                   *ring_);
        if (!built) return std::move(built).error();
        rep.tlas = built->tlas;
        rep.address = built->address;
        rep.updated = built->updated;
        (built->updated ? stats_.tlas_updates : stats_.tlas_builds)++;
        current_tlas_ = built->tlas;
        return rep;
    }

    // The address of the mesh object a draw_traits::mesh answer names (reference, pointer or shared_ptr).
    template <class MeshRef>
    static const void* mesh_address(const MeshRef& mesh) noexcept {
        if constexpr (std::is_pointer_v<MeshRef>) return static_cast<const void*>(mesh);
        else if constexpr (requires { mesh.get(); }) return static_cast<const void*>(mesh.get());
        else return static_cast<const void*>(std::addressof(mesh));
    }

    // Why a per-frame call cannot run now (after shutdown, outside a frame), or nothing.
    std::optional<error> frame_call_error(const char* what) const {
        if (!ring_) return used_after_shutdown(what);
        if (!contract_.in_frame())
            return make_error(errc::out_of_order, std::string(what) + ": no frame is being recorded (call "
                                                  "begin_frame first; a failed begin_frame or abandon_frame ends one)");
        return std::nullopt;
    }
    static error used_after_shutdown(const char* what) {
        return make_error(errc::out_of_order, std::string(what) + ": the manager was shut down");
    }
    // Notes a BLAS this frame wrote, for abandon_frame (surfaces: a refit's, kept for the rebuild).
    void note_written(blas_handle h, std::span<const surface_desc> surfaces = {}) {
        written_.push_back({h, static_cast<std::uint32_t>(written_surfaces_.size()),
                            static_cast<std::uint32_t>(surfaces.size())});
        written_surfaces_.insert(written_surfaces_.end(), surfaces.begin(), surfaces.end());
    }

    // The cache hands evicted and removed payloads here; they are destroyed once this frame completes.
    auto retire_payload() {
        return [this](blas_object&& o) { blas_->retire(o, contract_.frame(), *ring_); };
    }

    // After a removal: cancels the queued build and forgets pending refits and compactions of h.
    bool forget(blas_handle h) {
        if (!h.valid()) return false;
        queue_.cancel(h);
        for (std::size_t i = 0; i < refit_count_; ++i)
            if (refits_[i].handle == h) refits_[i].handle = blas_handle{};
        std::erase_if(compacting_, [&](blas_handle c) { return c == h; });
        stats_.blas_removed++;
        return true;
    }

    void note_error(pump_report& rep, const error& e) {
        if (!rep.first_error) rep.first_error = e;
    }
    // e, its message prefixed with the name of h's mesh ("mesh 800: ...").
    error about(blas_handle h, error e) const {
        if (const auto* entry = cache_.get(h)) e.message = entry->name() + ": " + e.message;
        return e;
    }

    void record_compactions(VkCommandBuffer cmd, pump_report& rep) {
        if (compacting_.empty()) return;
        compact_objects_.clear();
        for (blas_handle h : compacting_) compact_objects_.push_back(cache_.payload(h)); // null if stale: ignored
        rep.compaction = blas_->record_compactions(cmd, compact_objects_, contract_.frame(), contract_.completed(), *ring_);
        if (rep.compaction.failed != 0) // before compacting_ is compacted below: the index is into it
            note_error(rep, about(compacting_[rep.compaction.last_error_object], rep.compaction.last_error));
        // Swapped in place: tell the cache the new address; drop entries whose query is done (compacted or not).
        std::size_t keep = 0;
        for (std::size_t i = 0; i < compacting_.size(); ++i) {
            blas_object* o = compact_objects_[i];
            if (o == nullptr) continue;
            if (o->compaction_query >= 0) {
                compacting_[keep++] = compacting_[i];
                continue;
            }
            if (o->compacted && o->built_frame == contract_.frame()) {
                if (auto r = cache_.mark_compacted(compacting_[i], o->address, o->size); !r) note_error(rep, r.error());
                note_written(compacting_[i]);
                stats_.blas_compacted++;
            }
        }
        compacting_.resize(keep);
    }

    void record_refits(VkCommandBuffer cmd, pump_report& rep) {
        if (refit_count_ == 0) return;
        refit_inputs_.clear();
        refit_handles_.clear();
        for (std::size_t i = 0; i < refit_count_; ++i) {
            blas_object* o = cache_.payload(refits_[i].handle); // null once removed or evicted: skipped
            if (o == nullptr) continue;
            refit_inputs_.push_back({o, refits_[i].surfaces});
            refit_handles_.push_back(refits_[i].handle);
        }
        refit_count_ = 0;
        if (refit_inputs_.empty()) return;
        auto results = blas_->record_refits(cmd, refit_inputs_, contract_.frame(), *ring_);
        for (std::size_t i = 0; i < results.size(); ++i) {
            if (!results[i]) {
                note_error(rep, about(refit_handles_[i], results[i].error()));
                continue;
            }
            const blas_object* o = refit_inputs_[i].object;
            if (auto r = cache_.set_address(refit_handles_[i], o->address, o->size); !r) note_error(rep, r.error());
            note_written(refit_handles_[i], refit_inputs_[i].surfaces);
            ++rep.refit;
        }
        stats_.blas_refit += rep.refit;
    }

    void record_builds(VkCommandBuffer cmd, const build_budget& budget, pump_report& rep) {
        if (queue_.empty()) return;
        auto slice = queue_.next_slice(budget, contract_.frame(), [this](blas_handle h) { return cache_.wants_build(h); });
        if (slice.empty()) return;
        slice_.assign(slice.begin(), slice.end());
        build_inputs_.clear();
        for (const build_job& j : slice_) {
            const auto* e = cache_.get(j.handle);
            (void)cache_.mark_building(j.handle);
            blas_build_input in;
            in.surfaces = e->surfaces;
            in.allow_update = e->deformable;
            in.prefer_fast_build = e->deformable;
            in.allow_compaction = info_.compaction && !e->deformable;
            build_inputs_.push_back(in);
        }
        auto results = blas_->record_builds(cmd, build_inputs_, contract_.frame(), *ring_);
        for (std::size_t i = 0; i < results.size(); ++i) {
            const build_job& j = slice_[i];
            if (results[i]) {
                blas_object& o = results[i].value();
                const VkDeviceAddress address = o.address;
                const VkDeviceSize size = o.size;
                const bool compacts = o.compaction_query >= 0;
                if (auto r = cache_.mark_built(j.handle, std::move(o), address, size); !r) {
                    note_error(rep, about(j.handle, r.error()));
                    blas_->retire(results[i].value(), contract_.frame(), *ring_);
                    continue;
                }
                if (compacts) compacting_.push_back(j.handle);
                note_written(j.handle);
                ++rep.built;
                rep.triangles += j.triangles;
                continue;
            }
            error failure = about(j.handle, results[i].error());
            note_error(rep, failure);
            ++rep.failed;
            (void)cache_.mark_queued(j.handle);
            // Out of memory backs off and retries in smaller slices; bad input gives up at once (failure_kind_of).
            const failure_result fr = queue_.report_failure(j, contract_.frame(), failure_kind_of(results[i].code()));
            rep.backed_off += fr == failure_result::backed_off;
            if (fr == failure_result::gave_up) {
                (void)cache_.mark_building(j.handle);
                (void)cache_.mark_failed(j.handle, std::move(failure));
                ++rep.gave_up;
            }
        }
        stats_.blas_built += rep.built;
        stats_.blas_failed += rep.failed;
    }

    const dispatch* d_ = nullptr;
    manager_create_info info_{};
    std::optional<Allocator> owned_alloc_;
    Allocator* alloc_ = nullptr;
    std::optional<ring_type> ring_;
    cache_type cache_;
    build_queue queue_;
    tlas_packer packer_;
    std::optional<basic_blas_builder<Allocator>> blas_;
    std::optional<basic_tlas_builder<Allocator>> tlas_;
    frame_contract contract_;     // the frame numbers (frame(), completed_frame()) and the per-frame slots
    VkAccelerationStructureKHR current_tlas_ = VK_NULL_HANDLE; // this frame's TLAS: null until its build_tlas succeeded
    manager_stats stats_{};

    // Scratch reused across frames (no steady-state allocation).
    std::vector<blas_handle> compacting_;
    std::vector<blas_object*> compact_objects_;
    std::vector<refit> refits_; // the first refit_count_ are pending; the rest keep their storage for reuse
    std::size_t refit_count_ = 0;
    std::vector<blas_refit_input> refit_inputs_;
    std::vector<blas_handle> refit_handles_;
    std::vector<surface_desc> deformed_;
    std::vector<build_job> slice_;
    std::vector<blas_build_input> build_inputs_;
    std::vector<written_blas> written_;         // BLAS this frame wrote (abandon_frame)
    std::vector<surface_desc> written_surfaces_;
};

// The common case: keep every BLAS (the seed's policy), rtas's own sub-allocator.
using manager = basic_manager<>;

} // namespace rtas::vk

#endif // RTAS_VULKAN_MANAGER_HPP
