#ifndef RTAS_VULKAN_MANAGER_HPP
#define RTAS_VULKAN_MANAGER_HPP

// The facade: a BLAS cache per mesh, a build queue sliced across frames, non-blocking compaction and refit, a TLAS
// packed every frame from the engine's own draw context, and a deferred-delete ring that honours every frame in
// flight. Assembled from the generic core (blas_cache, build_queue, tlas_packer, deferred_delete) and the Vulkan
// pieces (block_allocator, blas_builder, tlas_builder, retained_tlas, device_instances). Its internals:
// manager_state.hpp (the parts), blas_pump.hpp (BLAS work per frame), retained_path.hpp (the retained TLAS and its
// cache glue), device_path.hpp (the device path and its cache and queue glue).
//
// Creation: `auto rt = std::move(*rtas::vk::manager::create(dispatch, info));` -- a value, movable at any time
// (mid-run included); the moved-from manager is shut down. Its types: rtas/vulkan/manager_types.hpp.
//
// A frame, on the render thread (frames count from 1; completed = frame - frames_in_flight, or 0 while none is):
//   ctx.wait_fence(completed);                          // the engine's own fence wait
//   rt.begin_frame(frame, completed);                   // destroys what completed frames retired; cache policy
//   rt.request(mesh);                                   // optional: ask ahead; answers "not ready" on a miss
//   rt.pump(cmd);                                       // compactions, refits, the next slice of BLAS builds
//   rt.build_tlas(cmd, draw_context);                   // pack instances (skipping not-ready meshes), build or
//                                                       // update, barrier for this frame's ray-query readers
//   rt.write_descriptor(frame_set, 1);                  // this frame's TLAS at binding 1 of the frame's set
//   if (rt.problems().any()) log(rt.problems().message()); // the frame's in-band errors (bad meshes, failures)
//   ... record the passes that trace, submit with the engine's own fence ...
//   rt.remove(mesh) / rt.remove_by_buffer(buffer)       // before the engine frees geometry; its buffers may be
//                                                       // destroyed once the current frame() has completed
// The order is checked (errc::out_of_order): pump before build_tlas, one build_tlas per frame, nothing before
// begin_frame or after shutdown. The frame contract (rtas/frame.hpp) hands the TLAS a per-frame slot only once the
// frame that used it last has completed (errc::slot_in_use otherwise: more frames in flight than frames_in_flight).
// A frame whose command buffer the engine drops instead of submitting (resize, minimise) is undone with
// abandon_frame(); never submit a command buffer after abandoning its frame.
//
// The retained path, beside the draw-list path: the engine adds each placement once and changes it by handle; a
// frame costs what changed (rtas/instance_set.hpp, rtas/vulkan/retained_tlas.hpp):
//   auto h = *rt.instances().add(mesh, transform);     // in a frame: requests the mesh, pins its BLAS in the cache
//   rt.instances().set_transform(h, moved);            // any time; remove(h) drops it; set_all_transforms(ts)
//                                                      // moves every instance (ts by handle index, handles())
//   ... per frame: begin_frame, pump, then instead of build_tlas:
//   rt.build_tlas_retained(cmd);                       // uploads the changed records, updates or rebuilds the
//                                                      // TLAS, or records nothing when nothing changed
// BLAS events reach the set without the engine: a build, compaction or refit rewrites the mesh's instances; an
// eviction, removal or abandoned build turns them into holes that frame. A mesh with retained instances is pinned
// (never evicted by the policy) until its last instance is removed. One TLAS path per frame.
//
// The device path (manager_create_info::device_instances.enabled): the engine's compute pass writes the instances
// through shaders/rtas/instances.glsl, from handles rt.request(mesh)->handle; rtas keeps a device BLAS table in step
// with the cache, so a stale, pending or failed handle yields an instance no ray hits (rtas/vulkan/device_instances.hpp):
//   ... per frame: begin_frame, pump, then instead of build_tlas:
//   auto view = *rt.record_blas_table(cmd);            // table copies, feedback clear; push `view` to the shader
//   auto out = *rt.device_instance_buffer(bound);      // optional: rtas's buffer for `bound` records (out.address)
//   ... the engine's pass writes `bound` records (the tail past its real count: rtas_unhittable_instance) ...
//   rt.build_tlas_device(cmd, {.count = bound});       // barrier, build, reader barrier, feedback copy
//   rt.device_feedback();                              // a completed frame's counters and requests, read without
//                                                      // waiting; requested meshes are raised to visible priority
//
// Never submits, never waits, never idles a queue: commands go into the engine's command buffer, submitted to one
// queue in frame order. shutdown() after the engine's idle wait (the destructor assumes the device idle). settled():
// no BLAS work left for what was asked; the whole state as text or JSON: rtas/vulkan/stats_string.hpp.
//
// Generic over mesh and draw-context types (templates checked by rtas::mesh_type, rtas::draw_context_type). Meshes
// are identified by mesh_traits::key or, without one, by shared_ptr ownership (a new mesh at a freed mesh's address
// never gets the old BLAS). Not thread-safe: one render thread.

#include <cstddef>
#include <cstdint>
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
#include "rtas/frame.hpp"
#include "rtas/instance_set.hpp"
#include "rtas/result.hpp"
#include "rtas/traits.hpp"
#include "rtas/vulkan/blas_builder.hpp"
#include "rtas/vulkan/descriptors.hpp"
#include "rtas/vulkan/device_instances.hpp"
#include "rtas/vulkan/device_budgets.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/manager_state.hpp"
#include "rtas/vulkan/manager_types.hpp"
#include "rtas/vulkan/memory.hpp"
#include "rtas/vulkan/retained_tlas.hpp"
#include "rtas/vulkan/tlas_builder.hpp"

namespace rtas::vk {

// basic_manager<Policy, Allocator>: see the header comment. Policy is a blas_cache_policy (keep_all_policy: keep
// every BLAS; lru_policy: evict under a byte budget). Allocator satisfies rtas::vk::allocator; with the default
// block_allocator the manager owns one, otherwise pass the engine's (it must outlive the manager).
template <blas_cache_policy Policy = keep_all_policy, allocator Allocator = block_allocator>
class basic_manager {
public:
    using cache_type = typename detail::manager_state<Policy, Allocator>::cache_type;
    using ring_type = typename detail::manager_state<Policy, Allocator>::ring_type;

    // Creates the manager on a device that has the extensions and features of rtas::vk::query_features. `d` must
    // outlive the manager. With external_allocator null the manager creates and owns an Allocator (only for
    // Allocator types with a create(const dispatch&, create_info) factory, such as block_allocator).
    // Returned by value: `auto rt = std::move(*rtas::vk::manager::create(d, info));`.
    static result<basic_manager> create(const dispatch& d, const manager_create_info& info = {},
                                        Allocator* external_allocator = nullptr, Policy policy = Policy{}) {
        if (info.frames_in_flight == 0)
            return make_error(errc::invalid_argument, "manager: frames_in_flight must be at least 1");
        if (info.queue.max_attempts == 0)
            return make_error(errc::invalid_argument, "manager: queue.max_attempts must be at least 1");
        basic_manager m(d, info, std::move(policy));
        if (auto r = m.s_->create_parts(external_allocator); !r) return std::move(r).error();
        return m;
    }

    basic_manager(const basic_manager&) = delete;
    basic_manager& operator=(const basic_manager&) = delete;
    // Moves the whole manager, mid-run included: every object, frame number and pending build goes along, and the
    // moved-from manager is shut down (is_shut_down(); every per-frame call fails with errc::out_of_order).
    basic_manager(basic_manager&& o) noexcept = default;
    // Shuts this manager down first (the device must be idle for what it held), then moves `o` in.
    basic_manager& operator=(basic_manager&& o) {
        if (this != &o) {
            shutdown();
            s_ = std::move(o.s_);
        }
        return *this;
    }

    // Destroys everything, assuming the device is idle (call shutdown() after your own vkDeviceWaitIdle).
    ~basic_manager() { shutdown(); }

    // ---- frame ------------------------------------------------------------------------------------------------
    // Starts `frame`. Frames are numbered from 1 and increase (by any step: timeline values work); `completed` is
    // the newest frame whose GPU work is known complete (after the engine's fence wait: frame - frames_in_flight),
    // 0 while none has; it never decreases. Everything retired at or before `completed` is destroyed now. Runs the
    // cache policy (evictions go through the ring). tlas() answers none until this frame's build_tlas. Call before
    // any other call of the frame. Errors: errc::out_of_order (frame 0 or not after the previous frame, completed
    // >= frame or decreasing, after shutdown); nothing is destroyed and no frame is current: every per-frame call
    // fails until a begin_frame succeeds, but abandon_frame still undoes the frame that was current.
    result<void> begin_frame(std::uint64_t frame, std::uint64_t completed) {
        if (is_shut_down()) return used_after_shutdown("begin_frame");
        s_->current_tlas = VK_NULL_HANDLE;
        if (auto r = s_->contract.begin(frame, completed); !r) return r;
        s_->pump.begin_frame();
        s_->problems = frame_problems{};
        s_->stats.frames++;
        s_->stats.objects_destroyed += s_->ring->collect(completed);
        s_->stats.blas_removed += s_->cache.collect_expired(s_->retire_payload()); // meshes whose shared_ptr owner died
        // Timestamps read (a failure is this frame's problem, in band); the byte budget before the policy runs.
        if (auto e = s_->budgets->begin_frame(completed, s_->cache)) s_->problems.timing_error = std::move(*e);
        s_->stats.blas_evicted += s_->cache.begin_frame(frame, completed, s_->retire_payload());
        s_->stats.device_requests_raised +=
            s_->device.begin_frame(frame, completed, s_->cache, s_->queue, s_->info.visible_priority);
        return {};
    }

    // Abandons the current frame: the engine dropped its command buffer (resize, minimise) and will never submit
    // it. Rolls back what the frame recorded: every BLAS it built, refit or compacted goes back to queued (its
    // structure retired unused) and is built again by a later pump(); the TLAS slot goes back to the frame that
    // used it before, the next TLAS is a full build, and tlas() answers none. Requests, removals and mark_deformed
    // calls of the frame stand (they changed no GPU state). The next begin_frame takes a later frame number; its
    // `completed` may count the abandoned frame as complete once the frames before it are. After a begin_frame that
    // failed, it abandons the frame that was current before. Errors: errc::out_of_order outside a frame (before
    // begin_frame, twice, after shutdown).
    result<void> abandon_frame() {
        if (is_shut_down()) return used_after_shutdown("abandon_frame");
        if (!s_->contract.abandonable())
            return make_error(errc::out_of_order, "abandon_frame: no frame is being recorded (call begin_frame first)");
        s_->pump.abandon(s_->pump_parts(), s_->retire_payload());
        s_->tlas->abandon(s_->contract.frame());
        s_->retained.abandon(s_->contract.frame());
        s_->device.abandon(s_->contract.frame(), s_->cache);
        s_->budgets->abandon(s_->contract.frame());
        s_->contract.abandon();
        s_->current_tlas = VK_NULL_HANDLE;
        return {};
    }

    // ---- BLAS ---------------------------------------------------------------------------------------------------
    // The BLAS of `mesh`: ready with its device address, or "not ready" (queued, building): skip the
    // instance this frame. A miss captures the mesh's surfaces and queues a build. Errors: the mesh's
    // geometry is invalid (errc::invalid_argument / out_of_range, with a message naming the surface); the cache is
    // unchanged. Accepts const Mesh& / const Mesh* for keyed meshes, std::shared_ptr<Mesh> for any mesh.
    // A mesh still queued gets the higher of its queued priority and `priority` (so a mesh requested ahead and
    // then drawn gets visible_priority). errc::out_of_order outside a frame or after shutdown.
    template <class MeshRef>
    result<blas_lookup> request(const MeshRef& mesh, std::uint32_t priority = 0) {
        if (auto e = frame_call_error("request")) return std::move(*e);
        return s_->request(mesh, priority);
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
        if (s_ == nullptr) return false;
        return s_->forget(s_->cache.remove(mesh, s_->retire_payload()));
    }

    // Removes the BLAS under `key` (mesh_traits::key) without touching any mesh.
    bool remove_key(std::uint64_t key) { return s_ != nullptr && s_->forget(s_->cache.remove_key(key, s_->retire_payload())); }

    // Removes every BLAS whose mesh uses `buffer` (as listed by mesh_traits buffers), e.g. when the engine retires
    // that vertex buffer: a VkBuffer, or the uint64 value mesh_traits::buffer reports. Queued builds of those meshes
    // are dropped. Returns how many were removed. Builds recorded this frame or in frames still in flight may read
    // the buffer: destroy it only once frame() has completed.
    template <class Buffer>
        requires(std::is_pointer_v<Buffer> || std::is_integral_v<Buffer>)
    std::size_t remove_by_buffer(Buffer buffer) {
        if (s_ == nullptr) return 0;
        std::uint64_t bits = 0;
        if constexpr (std::is_pointer_v<Buffer>) bits = static_cast<std::uint64_t>(reinterpret_cast<std::uintptr_t>(buffer));
        else bits = static_cast<std::uint64_t>(buffer); // VkBuffer is a uint64_t on 32-bit targets
        const std::size_t n = s_->cache.remove_by_buffer(bits, s_->retire_payload());
        s_->stats.blas_removed += n;
        return n; // queue entries of removed handles are dropped by next_slice's liveness check
    }

    // Marks a deformable mesh's vertices as changed this frame: the next pump() refits its BLAS (MODE_UPDATE), with
    // a full rebuild every blas.rebuild_after_updates refits. The mesh's current surfaces are read now (same
    // topology required; a different topology gets errc::update_not_allowed: remove and re-request instead); a mesh
    // whose first build is still queued is captured again whole, buffer handles included (remove_by_buffer follows).
    // Errors: not_found (no BLAS), update_not_allowed (not deformable, or a different topology), invalid_argument
    // (its build was given up on: remove it and request it again), out_of_order (outside a frame).
    template <class Mesh>
    result<void> mark_deformed(const Mesh& mesh) {
        using A = mesh_access<Mesh>;
        static_assert(A::keyed, "rtas::manager::mark_deformed: deformable meshes need a key (mesh_traits::key)");
        if (auto err = frame_call_error("mark_deformed")) return std::move(*err);
        return s_->pump.mark_deformed(s_->pump_parts(), mesh);
    }

    // Records this frame's BLAS work into cmd: compaction copies of BLAS whose compacted size is known (polled,
    // never waited on), refits of meshes marked deformed, then one batched build of the next slice of the queue
    // within `budget`. Ends with the barrier that makes the results visible to the TLAS build. Call once per
    // frame, before build_tlas: after it (or outside a frame, or after shutdown) nothing is recorded and
    // first_error says errc::out_of_order (BLAS written after the TLAS build would have no barrier to the readers).
    // With manager_create_info::device.gpu_time.frame_ns set, `budget` is where the GPU-time budget starts from
    // and what it keeps (rtas::time_slice): the slice is what the measured cost model fits into that time.
    pump_report pump(VkCommandBuffer cmd) { return pump(cmd, s_ != nullptr ? s_->info.budget : build_budget{}); }
    pump_report pump(VkCommandBuffer cmd, const build_budget& budget) { return pump_into(cmd, cmd, budget); }

    // pump with the new BLAS builds on a second queue (device.async.enabled; rtas/vulkan/async_builds.hpp): the
    // builds and their compacted-size queries go into build_cmd, which the engine submits to its build queue
    // and signals a semaphore that the submission of graphics_cmd waits for at the AS-build stage; compaction
    // copies, refits and, when the families differ with exclusive ownership, the acquire of each new BLAS go into
    // graphics_cmd (the release into build_cmd). On one queue: submit build_cmd before graphics_cmd. Errors as
    // pump's; errc::invalid_argument when async builds were not enabled at create().
    pump_report pump_async(VkCommandBuffer build_cmd, VkCommandBuffer graphics_cmd) {
        return pump_async(build_cmd, graphics_cmd, s_ != nullptr ? s_->info.budget : build_budget{});
    }
    pump_report pump_async(VkCommandBuffer build_cmd, VkCommandBuffer graphics_cmd, const build_budget& budget) {
        if (s_ != nullptr && !s_->info.device.async.enabled) {
            pump_report rep;
            rep.first_error = make_error(errc::invalid_argument, "pump_async: device.async.enabled was not set at create()");
            return rep;
        }
        return pump_into(build_cmd, graphics_cmd, budget);
    }

    // What the device budgets say now: the cost model's estimates, the last budget, the memory budget, the
    // compaction advice (rtas/vulkan/device_budgets.hpp).
    device_budget_stats device_stats() const noexcept {
        RTAS_ASSERT(s_ != nullptr && s_->budgets.has_value(), "manager::device_stats: after a move");
        return s_->budgets->stats();
    }

private:
    pump_report pump_into(VkCommandBuffer build_cmd, VkCommandBuffer cmd, const build_budget& budget) {
        pump_report rep;
        if (auto e = frame_call_error("pump")) {
            rep.first_error = std::move(*e);
            return rep;
        }
        if (s_->current_tlas != VK_NULL_HANDLE) {
            rep.first_error = make_error(errc::out_of_order,
                                         "pump: called after build_tlas in frame " + std::to_string(s_->contract.frame()) +
                                             ": BLAS written after the TLAS build are not ordered before this "
                                             "frame's ray queries; call pump before build_tlas");
            s_->problems.add(rep);
            return rep;
        }
        s_->pump.record(build_cmd, cmd, budget, s_->pump_parts(), rep,
                        [this](blas_handle h, bool refit) {
                            s_->retained.on_ready(s_->cache, h, refit, s_->contract.frame());
                        });
        s_->problems.add(rep);
        return rep;
    }

public:

    // ---- TLAS ---------------------------------------------------------------------------------------------------
    // Packs `dc` into this frame's instance buffer (one instance per mesh placement; objects whose BLAS is not
    // ready are skipped and their mesh is queued), then records the TLAS build — or an update, when the instance
    // count and BLAS set are unchanged — and the barrier for this frame's ray-query readers (tlas.reader_stages).
    // The instance buffer is sized by the packed (coalesced) count. Errors leave the previous TLAS state intact and
    // tlas() answering none for this frame; objects with bad transforms or fields are skipped and counted.
    // errc::out_of_order: a second call in one frame, outside a frame, after shutdown; errc::slot_in_use: the
    // frame found no TLAS slot whose last user completed (more frames in flight than frames_in_flight: the frame
    // stays current, what pump recorded stands); errc::capacity_exceeded: more
    // instances than the device's maxInstanceCount; errc::invalid_argument: a null command buffer (checked first:
    // nothing packed or queued); the allocator's (instance ring, TLAS or scratch growth).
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


    // ---- retained instances -------------------------------------------------------------------------------------
    // The manager's retained instance set, by handle: a view of this manager (copy it freely; it follows neither a
    // move of the manager nor its shutdown: take a new one). add() needs a frame; the others may be called any
    // time. Handles are generation-checked: a stale one is errc::stale_handle. The set is keyed by the cache's mesh
    // key: remove the instances of a mesh identified by pointer before it dies (a new mesh at its address would
    // take them over).
    class retained_instances {
    public:
        // Adds a placement of `mesh` (any mesh request() takes): requests the mesh at visible priority (a miss
        // queues its build; its instance is a hole until the BLAS is ready) and pins its cache entry while the mesh
        // has instances. The mesh's box (mesh_traits::bounds) goes to the set's refit-quality rule; without one,
        // instances count as points and motion as growth, so moving scenes rebuild more often. Errors, nothing added: the request's (invalid geometry; errc::out_of_order outside a frame),
        // the set's (errc::non_finite_transform, errc::out_of_range for a field), creating the retained TLAS's.
        // The transform: a transform3x4 (or anything that converts to one, or a braced list), or any other
        // transform_source (glm::mat4 with <rtas/glm.hpp>, ...), as build_tlas takes from a draw list.
        template <class MeshRef>
        result<instance_handle> add(const MeshRef& mesh, const transform3x4& transform = identity_transform,
                                    const instance_fields& fields = {}) {
            return m_->add_instance(mesh, transform, fields);
        }
        template <class MeshRef, transform_source Transform>
            requires(!std::is_same_v<std::remove_cvref_t<Transform>, transform3x4>)
        result<instance_handle> add(const MeshRef& mesh, const Transform& transform, const instance_fields& fields = {}) {
            return m_->add_instance(mesh, to_transform(transform), fields);
        }
        // As rtas::instance_set: O(1) (set_transforms: O(pairs)); a stale handle is errc::stale_handle. The
        // transform as add()'s.
        result<void> set_transform(instance_handle h, const transform3x4& t) {
            return live() != nullptr ? live()->set_transform(h, t) : path::stale("set_transform");
        }
        template <transform_source Transform>
            requires(!std::is_same_v<std::remove_cvref_t<Transform>, transform3x4>)
        result<void> set_transform(instance_handle h, const Transform& t) {
            return set_transform(h, to_transform(t));
        }
        result<void> set_transforms(std::span<const instance_handle> hs, std::span<const transform3x4> ts) {
            if (live() == nullptr) return hs.empty() ? result<void>{} : path::stale("set_transforms");
            return live()->set_transforms(hs, ts);
        }
        // As rtas::instance_set::set_all_transforms: every instance at once, ts[i] for the handle of index i
        // (handles()); ts.size() must be handles().size() (errc::invalid_argument). O(handles().size() + slots).
        result<void> set_all_transforms(std::span<const transform3x4> ts) {
            if (live() == nullptr)
                return ts.empty() ? result<void>{}
                                  : make_error(errc::invalid_argument, "instances().set_all_transforms: " +
                                                                           std::to_string(ts.size()) +
                                                                           " transforms for 0 handle indices (no instance "
                                                                           "added yet)");
            return live()->set_all_transforms(ts);
        }
        // Per handle index, the live handle or an invalid one: what set_all_transforms's span is parallel to.
        std::span<const instance_handle> handles() const {
            return live() != nullptr ? live()->handles() : std::span<const instance_handle>{};
        }
        result<void> set_fields(instance_handle h, const instance_fields& f) {
            return live() != nullptr ? live()->set_fields(h, f) : path::stale("set_fields");
        }
        // Removes the instance (a hole from this frame on); the last instance of a mesh unpins its BLAS, which the
        // cache policy may then evict like any other.
        result<void> remove(instance_handle h) {
            if (m_->s_ == nullptr) return path::stale("remove");
            return m_->s_->retained.remove(m_->s_->cache, h, m_->s_->contract.frame());
        }
        // Removes every instance of `mesh` (as remove() each; their handles go stale) and unpins its BLAS; returns
        // how many. The mesh is named as remove(mesh) names it: a keyed mesh is read for its key, a mesh without
        // one by pointer, never dereferenced. Instances of a removed or evicted mesh otherwise stay in the set,
        // invisible, and come back when the same key is built again. O(instances of the mesh).
        template <class MeshRef>
        std::size_t remove_mesh(const MeshRef& mesh) {
            const std::optional<std::uint64_t> key = cache_type::key_of(mesh);
            if (m_->s_ == nullptr || !key) return 0;
            return m_->s_->retained.remove_mesh(m_->s_->cache, *key, m_->s_->contract.frame());
        }
        bool contains(instance_handle h) const { return live() != nullptr && live()->contains(h); }
        std::size_t size() const { return live() != nullptr ? live()->size() : 0; }
        // The set itself (records, status, stats), once the first add or build_tlas_retained created it.
        const basic_instance_set<std::uint64_t>* set() const { return live(); }

    private:
        friend class basic_manager;
        using path = typename basic_manager::retained_path;
        explicit retained_instances(basic_manager* m) : m_(m) {}
        // Null until the retained path exists (the first add or build_tlas_retained creates it).
        basic_instance_set<std::uint64_t>* live() const { return m_->s_ != nullptr ? m_->s_->retained.set() : nullptr; }
        basic_manager* m_;
    };
    retained_instances instances() noexcept { return retained_instances{this}; }

    // The retained path's TLAS for this frame, instead of build_tlas: collects the set's changes, uploads exactly
    // the changed records (one copy region per run) into the persistent instance buffer and updates the TLAS, or
    // rebuilds it (first build, slots added, holes or refit growth past the set's update_policy), or records
    // nothing when nothing changed (the answer is then the last built TLAS, which stays exact). tlas() and
    // write_descriptor answer it for this frame. Errors as build_tlas's (errc::out_of_order: twice in a frame, or
    // after build_tlas; errc::slot_in_use; errc::capacity_exceeded; errc::invalid_argument for a null command
    // buffer), and the allocator's.
    result<retained_frame> build_tlas_retained(VkCommandBuffer cmd) {
        if (auto e = frame_call_error("build_tlas_retained")) return std::move(*e);
        if (s_->current_tlas != VK_NULL_HANDLE)
            return make_error(errc::out_of_order, "build_tlas_retained: frame " + std::to_string(s_->contract.frame()) +
                                                      " has a TLAS already; one TLAS path per frame");
        if (cmd == VK_NULL_HANDLE) return make_error(errc::invalid_argument, "build_tlas_retained: null command buffer");
        if (auto r = s_->retained.ensure(*s_->d, *s_->alloc, s_->info); !r) return std::move(r).error();
        auto slot = s_->contract.acquire();
        if (!slot) return std::move(slot).error();
        s_->retained.before_record(s_->contract.frame());
        auto built = s_->retained.tlas()->record(cmd, *slot, s_->contract.completed(), *s_->ring);
        if (!built) return std::move(built).error();
        s_->retained.recorded();
        switch (built->decision.action) {
        case build_action::none: ++s_->stats.tlas_skipped; break;
        case build_action::update: ++(built->updated ? s_->stats.tlas_updates : s_->stats.tlas_builds); break;
        case build_action::rebuild: ++s_->stats.tlas_builds; break;
        }
        s_->current_tlas = built->tlas;
        return built;
    }
    // ---- device path --------------------------------------------------------------------------------------------
    // The device path's table for this frame (device_instances.enabled): records, into cmd, the copies of the BLAS
    // table entries that changed since the last frame (one region per run), the clear of this frame's feedback and
    // the barriers around them (device_instances.writer_stages, rtas/vulkan/device_instances.hpp), and answers the
    // view the engine's shader gets (push constant or uniform, shaders/rtas/instances.glsl). Call after pump (the
    // table then includes the BLAS it built) and before the engine's pass, in every frame whose pass resolves
    // handles; a READY entry in it is safe for this frame's TLAS only. Errors, nothing recorded:
    // errc::invalid_argument (device_instances.enabled not set at create(), null cmd), errc::out_of_order (outside a
    // frame, twice in a frame, after this frame's TLAS), errc::slot_in_use, the allocator's (table growth).
    result<device_frame_view> record_blas_table(VkCommandBuffer cmd) {
        if (auto e = device_call_error("record_blas_table")) return std::move(*e);
        if (s_->device.recorded(s_->contract.frame()))
            return make_error(errc::out_of_order, "record_blas_table: called twice in frame " +
                                                      std::to_string(s_->contract.frame()));
        if (s_->current_tlas != VK_NULL_HANDLE)
            return make_error(errc::out_of_order, "record_blas_table: frame " + std::to_string(s_->contract.frame()) +
                                                      " has a TLAS already (record the table before the pass and the build)");
        auto slot = s_->contract.acquire();
        if (!slot) return std::move(slot).error();
        return s_->device.record(cmd, *slot, s_->cache, *s_->ring);
    }

    // This frame's rtas-owned instance buffer for `count` records (device_instance_range: buffer, a 256-byte
    // aligned offset and device address, size, capacity >= count; STORAGE_BUFFER | TRANSFER_DST | AS build input |
    // device address usage), for the engine's pass to write (through the address, a storage-buffer binding, or
    // transfers with device_instances.writer_stages including TRANSFER); build_tlas_device with address 0 builds from
    // it. One range per frame: asked again it answers the same range. Grows as needed (the old buffer retired with
    // the frame). Errors: as record_blas_table's, errc::out_of_order before this frame's record_blas_table,
    // errc::invalid_argument for count 0 or for a count this frame's range would have to grow for,
    // errc::capacity_exceeded past maxInstanceCount.
    result<device_instance_range> device_instance_buffer(std::uint32_t count) {
        if (auto e = device_call_error("device_instance_buffer")) return std::move(*e);
        auto slot = s_->contract.acquire();
        if (!slot) return std::move(slot).error();
        return s_->device.get()->instance_buffer(*slot, count, *s_->ring);
    }

    // The device path's TLAS for this frame, from the `in.count` records the engine's pass wrote at `in.address`
    // (0: rtas's buffer, device_instance_buffer): the barrier from the pass's writes to the build's reads, the build
    // (an update only with in.may_update, device_instances.allow_update, the same count as the last build, no table
    // entry uploaded since it and fewer than rebuild_every updates chained), the reader barrier
    // (tlas.reader_stages), and the copy of this frame's feedback for a later device_feedback(). tlas() and
    // write_descriptor answer it. Call after record_blas_table and the pass. Errors, nothing recorded:
    // errc::out_of_order (outside a frame, no record_blas_table this frame, address 0 without this frame's
    // device_instance_buffer, this frame has a TLAS already: one TLAS path per frame), errc::invalid_argument (not
    // enabled, null cmd, count 0, an address not 16-byte aligned: VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03715,
    // more records than rtas's buffer holds), errc::capacity_exceeded (past maxInstanceCount), the allocator's.
    result<tlas_report> build_tlas_device(VkCommandBuffer cmd, const device_instances_input& in) {
        if (auto e = device_call_error("build_tlas_device")) return std::move(*e);
        if (s_->current_tlas != VK_NULL_HANDLE)
            return make_error(errc::out_of_order, "build_tlas_device: frame " + std::to_string(s_->contract.frame()) +
                                                      " has a TLAS already; one TLAS path per frame");
        if (!s_->device.recorded(s_->contract.frame()))
            return make_error(errc::out_of_order, "build_tlas_device: frame " + std::to_string(s_->contract.frame()) +
                                                      " recorded no BLAS table (call record_blas_table first)");
        auto slot = s_->contract.acquire();
        if (!slot) return std::move(slot).error();
        auto built = s_->device.get()->build(cmd, *slot, in, *s_->ring);
        if (!built) return std::move(built).error();
        tlas_report rep;
        rep.tlas = built->tlas;
        rep.address = built->address;
        rep.updated = built->updated;
        (built->updated ? s_->stats.tlas_updates : s_->stats.tlas_builds)++;
        s_->current_tlas = built->tlas;
        return rep;
    }

    // The newest completed frame's feedback (frame 0: none read yet), read at begin_frame without waiting: the
    // not-ready, stale and failed counts and the pending handles the shader asked for (each once per frame).
    // begin_frame also raised each asked-for mesh still queued to visible priority. Empty when not enabled.
    const rtas::vk::device_feedback& device_feedback() const noexcept {
        static const rtas::vk::device_feedback none{};
        return s_ ? s_->device.feedback() : none;
    }
    // The device path, or nullptr when not enabled (or after shutdown).
    const basic_device_instances<Allocator>* device_instances() const noexcept { return s_ ? s_->device.get() : nullptr; }

    // The retained path's builder, or nullptr before its first use.
    const basic_retained_tlas<Allocator>* retained_tlas() const noexcept {
        return s_ ? s_->retained.tlas() : nullptr;
    }

    // This frame's TLAS, for the descriptor write: VK_NULL_HANDLE until this frame's build_tlas succeeded (also
    // after a failed one, and after abandon_frame), never an older frame's. One TLAS per frame in flight: rewrite
    // the frame's descriptor each frame (write_descriptor).
    VkAccelerationStructureKHR tlas() const noexcept { return s_ ? s_->current_tlas : VK_NULL_HANDLE; }

    // Writes this frame's TLAS into `set` at `binding`. Errors, nothing written: errc::not_ready when this frame
    // has no TLAS (build_tlas not called yet, or it failed; a null handle needs the nullDescriptor feature).
    result<void> write_descriptor(VkDescriptorSet set, std::uint32_t binding = tlas_binding{}.binding) const {
        if (tlas() == VK_NULL_HANDLE)
            return make_error(errc::not_ready, "write_descriptor: no TLAS in frame " + std::to_string(frame()) +
                                                   " (build_tlas not called yet, or it failed)");
        return write_tlas_descriptor(*s_->d, set, s_->current_tlas, binding);
    }

    // ---- shutdown -----------------------------------------------------------------------------------------------
    // Destroys every BLAS, TLAS, buffer and pending garbage. The engine must have waited for the device to idle.
    // The manager is unusable afterwards. Idempotent.
    void shutdown() {
        if (is_shut_down()) return;
        s_->cache.clear(s_->retire_payload());
        s_->queue.clear();
        s_->pump.clear();
        s_->problems = frame_problems{};
        s_->current_tlas = VK_NULL_HANDLE;
        s_->retained.reset();
        s_->device.reset();
        s_->tlas.reset();
        s_->refit_blas.reset();
        s_->blas.reset();
        s_->budgets.reset();
        s_->stats.objects_destroyed += s_->ring->flush();
        s_->ring.reset();
        s_->owned_alloc.reset();
    }

    // ---- introspection ------------------------------------------------------------------------------------------
    // deletes(), blas_builder(), tlas_builder() and memory() name objects shutdown() destroys: not after it
    // (asserted; is_shut_down() says which). The others stay valid.
    const cache_type& cache() const noexcept {
        RTAS_ASSERT(s_ != nullptr, "manager::cache: after a move");
        return s_->cache;
    }
    const build_queue& queue() const noexcept {
        RTAS_ASSERT(s_ != nullptr, "manager::queue: after a move");
        return s_->queue;
    }
    const ring_type& deletes() const noexcept {
        RTAS_ASSERT(!is_shut_down(), "manager::deletes: after shutdown() or a move");
        return *s_->ring;
    }
    const manager_stats& stats() const noexcept {
        RTAS_ASSERT(s_ != nullptr, "manager::stats: after a move");
        return s_->stats;
    }
    // What went wrong in the current frame so far, in band: this frame's pump() and build_tlas() reports combined
    // (frame_problems says which sources count). Reset by begin_frame; empty after shutdown or a move.
    //   if (const auto& p = rt.problems(); p.any()) log(p.message());
    const frame_problems& problems() const noexcept {
        static const frame_problems none{};
        return s_ ? s_->problems : none;
    }

    // The BLAS work still to come for the meshes asked for (pending_work says what counts), and whether there is
    // none: every requested mesh is built (compacted, refit as marked) or given up on, and the frame that recorded
    // the last of it has completed. O(cached meshes). Nothing is pending after shutdown or a move.
    pending_work pending() const {
        pending_work w;
        if (is_shut_down()) return w;
        s_->cache.for_each([&](blas_handle h, const auto&) { w.builds += s_->cache.wants_build(h); });
        w.compactions = s_->pump.compactions_pending();
        w.refits = s_->pump.refits_pending();
        w.last_write_frame = s_->pump.last_write_frame();
        w.gpu_pending = w.last_write_frame > s_->contract.completed();
        return w;
    }
    bool settled() const { return pending().settled(); }

    // Every mesh whose build was given up on (state failed), with the error that ended it. Remove one and request
    // it again to retry. O(cached meshes); allocates the answer.
    std::vector<failed_mesh> failed_meshes() const { return s_ != nullptr ? s_->cache.failed() : std::vector<failed_mesh>{}; }
    const basic_blas_builder<Allocator>& blas_builder() const noexcept {
        RTAS_ASSERT(s_ != nullptr && s_->blas.has_value(), "manager::blas_builder: after shutdown() or a move");
        return *s_->blas;
    }
    const basic_tlas_builder<Allocator>& tlas_builder() const noexcept {
        RTAS_ASSERT(s_ != nullptr && s_->tlas.has_value(), "manager::tlas_builder: after shutdown() or a move");
        return *s_->tlas;
    }
    Allocator& memory() noexcept {
        RTAS_ASSERT(!is_shut_down(), "manager::memory: after shutdown() or a move");
        return *s_->alloc;
    }
    const Allocator& memory() const noexcept {
        RTAS_ASSERT(!is_shut_down(), "manager::memory: after shutdown() or a move");
        return *s_->alloc;
    }
    bool is_shut_down() const noexcept { return s_ == nullptr || !s_->ring.has_value(); }
    std::uint64_t frame() const noexcept { return s_ ? s_->contract.frame() : 0; }
    std::uint64_t completed_frame() const noexcept { return s_ ? s_->contract.completed() : 0; }

    // Vulkan's minimum for maxInstanceCount (2^24). build_tlas checks the packed count against the device's own
    // limit (tlas_builder), not this constant.
    static constexpr std::size_t max_instance_count = std::size_t{1} << 24;

private:
    basic_manager(const dispatch& d, const manager_create_info& info, Policy policy)
        : s_(std::make_unique<state>(d, info, std::move(policy))) {}

    // ---- retained path ------------------------------------------------------------------------------------------
    using retained_path = typename detail::manager_state<Policy, Allocator>::retained_type;
    template <class MeshRef>
    result<instance_handle> add_instance(const MeshRef& mesh, const transform3x4& transform, const instance_fields& fields) {
        if (auto e = frame_call_error("instances().add")) return std::move(*e);
        if (auto r = s_->retained.ensure(*s_->d, *s_->alloc, s_->info); !r) return std::move(r).error();
        // A placement the set refuses must not leave a requested (queued, unpinned) BLAS behind.
        if (auto c = retained_path::set_type::check_placement(transform, fields); !c) return std::move(c).error();
        auto look = s_->request(mesh, s_->info.visible_priority);
        if (!look) return std::move(look).error();
        return s_->retained.add(s_->cache, *look, mesh_bounds(mesh), transform, fields);
    }
    // mesh_traits::bounds of what request() took (a mesh, a pointer to one, or a shared_ptr; non-null once the
    // request succeeded).
    template <class MeshRef>
    static aabb mesh_bounds(const MeshRef& mesh) {
        if constexpr (requires { *mesh; }) return mesh_access<mesh_of_t<MeshRef>>::bounds(*mesh);
        else return mesh_access<mesh_of_t<MeshRef>>::bounds(mesh);
    }

    template <class DrawContext>
    result<tlas_report> build_tlas_impl(VkCommandBuffer cmd, const DrawContext& dc) {
        if (auto e = frame_call_error("build_tlas")) return std::move(*e);
        if (s_->current_tlas != VK_NULL_HANDLE)
            return make_error(errc::out_of_order, "build_tlas: called twice in frame " + std::to_string(s_->contract.frame()) +
                                                      "; one TLAS per frame: put every render object in one draw "
                                                      "context");
        if (cmd == VK_NULL_HANDLE) // before the slot and the packing: nothing taken, no mesh queued
            return make_error(errc::invalid_argument, "build_tlas: null command buffer");
        auto slot = s_->contract.acquire();
        if (!slot) return std::move(slot).error();
        tlas_report rep;
        if (auto packed = s_->pack_draw_list(*slot, dc, rep); !packed) return std::move(packed).error();
        // An update needs the same BLAS in the same instance slots as the build it refits: the packer's order key
        // (a Morton reorder or a swapped BLAS forces a rebuild; moved transforms alone do not).
        auto built = s_->tlas->record(cmd, *slot, static_cast<std::uint32_t>(rep.pack.written), rep.pack.order_key,
                                      *s_->ring);
        if (!built) return std::move(built).error();
        rep.tlas = built->tlas;
        rep.address = built->address;
        rep.updated = built->updated;
        (built->updated ? s_->stats.tlas_updates : s_->stats.tlas_builds)++;
        s_->current_tlas = built->tlas;
        s_->problems.add(rep);
        return rep;
    }

    // Why a per-frame call cannot run now (after shutdown, outside a frame), or nothing.
    std::optional<error> frame_call_error(const char* what) const {
        if (is_shut_down()) return used_after_shutdown(what);
        if (!s_->contract.in_frame())
            return make_error(errc::out_of_order, std::string(what) + ": no frame is being recorded (call "
                                                  "begin_frame first; a failed begin_frame or abandon_frame ends one)");
        return std::nullopt;
    }
    // frame_call_error, or errc::invalid_argument when the device path was not enabled at create().
    std::optional<error> device_call_error(const char* what) const {
        if (auto e = frame_call_error(what)) return e;
        if (s_->device.get() == nullptr)
            return make_error(errc::invalid_argument, std::string(what) + ": device_instances.enabled was not set at create()");
        return std::nullopt;
    }
    static error used_after_shutdown(const char* what) {
        return make_error(errc::out_of_order, std::string(what) + ": the manager was shut down");
    }
    using state = detail::manager_state<Policy, Allocator>;
    std::unique_ptr<state> s_;
};

// The common case: keep every BLAS, rtas's own sub-allocator.
using manager = basic_manager<>;

} // namespace rtas::vk

#endif // RTAS_VULKAN_MANAGER_HPP
