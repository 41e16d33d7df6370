#ifndef RTAS_BLAS_CACHE_HPP
#define RTAS_BLAS_CACHE_HPP

// Cache of bottom-level acceleration structures, one entry per mesh identity. Makes no Vulkan calls: the backend
// builds, and stores its object (Payload) here. The cache never interprets Payload.
//
// Identity. A mesh with a key (mesh_traits<Mesh>::key) is identified by that key: copies with the same key share one
// entry. A mesh without a key must be passed as std::shared_ptr: the key is its address and the entry remembers a
// weak_ptr to the owner, so a new mesh allocated at a freed mesh's address is recognised as new and never gets the
// old BLAS (no ABA). At request time the entry captures copies of the surface_descs and buffer handles;
// the backend builds from those, and remove / remove_by_buffer never touch a mesh object, so a mesh may be freed at
// any time. An entry whose shared_ptr owner has died is never built (wants_build answers false) and is removed by
// collect_expired, its payload going to `retire` like any removal.
//
// Keys are one namespace shared by every mesh type: the engine keeps them unique across types (a TerrainTile and a
// Mesh may not both use id 800). A request whose key names an entry of another mesh type is an error
// (errc::invalid_argument, and an RTAS_ASSERT in debug builds), never a silent share; so is, in debug builds, a key
// arriving again with different geometry (the captured geometry's hash is compared under RTAS_ASSERT).
//
// Validation. Every miss is checked by the one rtas::surface_validator with the device's limits
// (set_surface_limits; the manager passes the builder's), so geometry the builder would reject never enters the
// cache. Every error about a mesh names it: "mesh 800" (its key) or "mesh 0x55d0c0a0" (its address).
//
// Requests from other threads. A loader thread captures a mesh with rtas::capture_mesh(mesh, cache.capture_rules())
// (rtas/mesh_capture.hpp: pure, thread-safe) and the owner thread submits the value with request(captured, ...),
// directly or through rtas::request_queue; the mesh itself is never touched on the owner thread.
//
// Entries. The table itself -- dense handles, key map, LRU order and pins, the backend's state transitions, retire
// (retire(payload), or retire(payload, key) when the callable takes the key) -- is basic_blas_entry_table
// (rtas/blas_entry_table.hpp), which the cache extends; states and handles: rtas/blas_entry.hpp. This header adds
// what enters (requests) and leaves (removal by key, mesh, buffer or dead owner; eviction by the policy,
// rtas/blas_cache_policy.hpp). Per-frame path (request / find / get / touch on a cached mesh) is allocation-free.
// Exceptions: rtas throws nothing itself; std::bad_alloc from a capture (a miss) propagates with the cache unchanged.
// Not thread-safe: one owner thread.

#include <concepts>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <type_traits>
#include <utility>

#include "rtas/blas_cache_policy.hpp"
#include "rtas/blas_entry.hpp"
#include "rtas/blas_entry_table.hpp"
#include "rtas/config.hpp"
#include "rtas/detail/hash.hpp"
#include "rtas/fwd.hpp"
#include "rtas/mesh_capture.hpp"
#include "rtas/result.hpp"
#include "rtas/surface_validator.hpp"
#include "rtas/traits.hpp"

namespace rtas {

struct blas_cache_create_info {
    // Entries reserved up front (slots and key map), so the first frames do not reallocate.
    std::uint32_t initial_capacity = 0;
    // A mesh with more surfaces is rejected (errc::out_of_range). Vulkan's maxGeometryCount is at least 2^24.
    std::uint32_t max_surfaces_per_mesh = 1u << 16;
    // The device's limits for the surface validator (rtas::vk::query_surface_limits); the default checks formats
    // against the mandatory list only.
    surface_limits limits{};
};

// basic_blas_cache<Payload, Policy>. Payload: the backend's BLAS object (e.g. {VkAccelerationStructureKHR, address,
// allocation, bytes}); must be move-constructible; owned by the cache while cached and handed to `retire` (a
// callable taking Payload&&, e.g. forwarding to a deferred-delete ring with the current frame) when the entry is
// removed, evicted, replaced or cleared. The cache destructor asserts that no payload is left (call clear()).
template <class Payload, class Policy>
class basic_blas_cache : public basic_blas_entry_table<Payload> {
    static_assert(blas_cache_policy<Policy>, "rtas::blas_cache_policy<Policy> not satisfied: needs "
                                             "wants_eviction(policy_frame) and may_evict(policy_frame, policy_entry)");
    using table = basic_blas_entry_table<Payload>;
    using typename table::slot;
    using table::npos, table::slots_, table::map_, table::lru_tail_, table::resident_, table::owned_, table::frame_,
        table::completed_;
    using table::live, table::stale, table::answer, table::reserve_slot, table::commit, table::remove_slot,
        table::touch_slot, table::same_owner, table::owner_expired;

public:
    using payload_type = Payload;
    using policy_type = Policy;
    using entry_type = blas_entry<Payload>;

    explicit basic_blas_cache(const blas_cache_create_info& info = {}, Policy policy = Policy{})
        : table(info.initial_capacity), info_(info), policy_(std::move(policy)), validator_(info.limits) {}

    // ---- identity helpers (never dereference) -------------------------------------------------------------------
    // Key of a mesh without mesh_traits::key: its address. Works on freed pointers (no dereference).
    static std::uint64_t pointer_key(const void* p) noexcept { return detail::pointer_key(p); }
    // What capture_mesh checks a mesh against: this cache's limits (copy it to loader threads).
    mesh_capture_rules capture_rules() const noexcept { return {validator_, info_.max_surfaces_per_mesh}; }

    // ---- per-frame path -----------------------------------------------------------------------------------------
    // Looks the mesh up at `frame` and marks it used; on a miss validates the mesh, captures its surfaces and buffer
    // handles and creates a queued entry (queued_now = true; push it to the build queue). Bad meshes get an error
    // and leave the cache untouched. Accepts const Mesh& / const Mesh* (keyed meshes) or std::shared_ptr<Mesh>
    // (any mesh). On a shared_ptr whose address matches an entry by address of a different (dead) owner, that stale
    // entry is removed first, its payload going to retire (ABA); an address that equals a keyed mesh's key is the
    // type clash above (errc::invalid_argument), the keyed entry untouched. Hit: O(1), allocation-free.
    template <class Mesh, class Retire>
    result<blas_lookup> request(const std::shared_ptr<Mesh>& mesh, std::uint64_t frame, Retire&& retire) {
        return detail::visit_shared_mesh<result<blas_lookup>>(
            mesh, "request", [&](const auto& m) { return request(m, frame, retire); },
            [&](const auto& m, std::uint64_t key) {
                const std::uint32_t i = map_.find(key);
                if (i != detail::flat_u64_map::npos && slots_[i].e.by_pointer && !same_owner(slots_[i].owner, mesh))
                    remove_slot(i, retire); // else a keyed entry: request_impl answers the type clash
                std::weak_ptr<const void> owner = std::static_pointer_cast<const void>(mesh);
                return request_impl(m, key, &owner, frame);
            });
    }
    template <class Mesh, class Retire>
    result<blas_lookup> request(const Mesh& mesh, std::uint64_t frame, Retire&& retire) {
        (void)retire; // only the shared_ptr route can meet a stale entry (ABA)
        if constexpr (detail::require_keyed_mesh_type<Mesh>()) return request_impl(mesh, mesh_access<Mesh>::key(mesh), nullptr, frame);
        else return make_error(errc::invalid_argument, "not a keyed mesh type"); // unreachable
    }
    template <class Mesh, class Retire>
    result<blas_lookup> request(const Mesh* mesh, std::uint64_t frame, Retire&& retire) {
        if (!mesh) return make_error(errc::invalid_argument, "request: null mesh pointer");
        return request(*mesh, frame, retire);
    }
    template <class Mesh, class Retire>
    result<blas_lookup> request(Mesh* mesh, std::uint64_t frame, Retire&& retire) {
        return request(static_cast<const Mesh*>(mesh), frame, retire);
    }
    // The same for a mesh captured earlier, possibly on another thread (rtas::capture_mesh). A hit answers as above
    // and drops the capture; a miss checks the captured surfaces again against this cache's limits (O(surfaces),
    // allocation-free when they pass) and moves them into the new entry. A capture by address whose owner has died
    // since is errc::not_found, leaving the cache unchanged (a live entry at that address is another mesh); one whose
    // address equals a keyed mesh's key is the type clash (errc::invalid_argument), as for request(shared_ptr).
    template <class Retire>
    result<blas_lookup> request(captured_mesh&& mesh, std::uint64_t frame, Retire&& retire) {
        if (mesh.by_pointer && mesh.owner.expired())
            return make_error(errc::not_found, mesh.name() + ": the mesh died before its capture was submitted");
        const std::uint32_t found = map_.find(mesh.key);
        if (found != detail::flat_u64_map::npos) {
            if (mesh.by_pointer && slots_[found].e.by_pointer && !same_owner(slots_[found].owner, mesh.owner)) {
                remove_slot(found, retire); // a dead mesh's entry at this address (ABA)
            } else {
                if (result<void> h = check_hit(found, mesh.type); !h) return std::move(h).error();
                RTAS_ASSERT(mesh.geometry_hash == slots_[found].e.geometry_hash,
                            "rtas::blas_cache: a key arrived again with different geometry (remove it first)");
                touch_slot(found, frame);
                return answer(found, false);
            }
        }
        const std::string name = mesh.name();
        if (mesh.surfaces.size() > info_.max_surfaces_per_mesh)
            return make_error(errc::out_of_range, name + " has " + std::to_string(mesh.surfaces.size()) +
                                                      " surfaces, more than max_surfaces_per_mesh " +
                                                      std::to_string(info_.max_surfaces_per_mesh));
        if (result<void> v = validator_.check(mesh.surfaces, name); !v) return std::move(v).error();
        const std::uint32_t i = reserve_slot();
        return commit(i, std::move(mesh), frame);
    }

    // Captures a queued entry (its build has not been recorded yet) again from its mesh, e.g. a deformable mesh whose
    // vertices moved to another buffer before its first build: its surfaces, buffer handles (so remove_by_buffer
    // finds the new buffer), triangle and byte estimates and geometry hash follow the mesh. The mesh passes the same
    // checks as at request time; same type and surface count required. Allocates only if the buffer list grows.
    template <class Mesh>
        requires mesh_type<Mesh>
    result<void> set_surfaces(blas_handle h, const Mesh& mesh) {
        using A = mesh_access<Mesh>;
        if (!live(h)) return stale("set_surfaces");
        entry_type& e = slots_[h.index].e;
        if (e.state != blas_state::queued)
            return make_error(errc::invalid_argument, std::string("set_surfaces: entry is ") + to_string(e.state));
        const std::size_t n = A::surface_count(mesh);
        if (n != e.surfaces.size())
            return make_error(errc::update_not_allowed, "set_surfaces: " + std::to_string(n) +
                                                            " surfaces, the entry has " + std::to_string(e.surfaces.size()));
        if (result<void> t = check_hit(h.index, &detail::mesh_type_tag<Mesh>); !t) return t;
        if (result<void> v = detail::check_mesh(mesh, e.name(), capture_rules()); !v) return v;
        const std::size_t nb = A::buffer_count(mesh);
        e.buffers.reserve(nb); // the one allocation: a bad_alloc leaves the entry as it was
        for (std::size_t s = 0; s < n; ++s) e.surfaces[s] = A::surface(mesh, s);
        e.buffers.clear();
        for (std::size_t b = 0; b < nb; ++b) e.buffers.push_back(A::buffer(mesh, b));
        e.triangle_estimate = A::triangle_estimate(mesh);
        e.byte_estimate = A::byte_estimate(mesh);
        e.geometry_hash = detail::geometry_hash(mesh, e.deformable);
        return {};
    }
    // Replaces the captured surfaces of a queued entry with surfaces of the same topology, keeping its buffer
    // handles, estimates and geometry hash (the pump's undo of a refit, whose topology was checked). Same surface
    // count required.
    result<void> set_surfaces(blas_handle h, std::span<const surface_desc> surfaces) {
        if (!live(h)) return stale("set_surfaces");
        entry_type& e = slots_[h.index].e;
        if (e.state != blas_state::queued)
            return make_error(errc::invalid_argument, std::string("set_surfaces: entry is ") + to_string(e.state));
        if (surfaces.size() != e.surfaces.size())
            return make_error(errc::update_not_allowed, "set_surfaces: " + std::to_string(surfaces.size()) +
                                                            " surfaces, the entry has " + std::to_string(e.surfaces.size()));
        if (result<void> v = validator_.check(surfaces, e.name()); !v) return v;
        std::copy(surfaces.begin(), surfaces.end(), e.surfaces.begin());
        return {};
    }

    // ---- removal (never dereferences a mesh) --------------------------------------------------------------------
    // Removes the entry under key; its payload (if any) goes to retire; its handle becomes stale (so the build queue
    // drops a queued job). Returns the removed handle, or an invalid handle if there was none.
    template <class Retire>
    blas_handle remove_key(std::uint64_t key, Retire&& retire) {
        const std::uint32_t i = map_.find(key);
        if (i == detail::flat_u64_map::npos) return {};
        const blas_handle h{i, slots_[i].generation};
        remove_slot(i, retire);
        return h;
    }
    // The key the cache files a mesh under, as request and remove name it: a keyed mesh's key, others their address
    // (shared_ptr or raw pointer; never dereferenced, so a freed pointer is fine); none for a null keyed pointer.
    template <class Mesh>
    static std::optional<std::uint64_t> key_of(const std::shared_ptr<Mesh>& mesh) {
        return key_of(mesh.get());
    }
    template <class Mesh>
    static std::optional<std::uint64_t> key_of(const Mesh* mesh) {
        if constexpr (keyed_mesh_type<std::remove_cv_t<Mesh>>) {
            if (mesh == nullptr) return std::nullopt;
            return mesh_access<std::remove_cv_t<Mesh>>::key(*mesh);
        } else {
            return pointer_key(mesh); // no dereference: the mesh may be gone
        }
    }
    template <class Mesh>
        requires(!std::is_pointer_v<Mesh>)
    static std::optional<std::uint64_t> key_of(const Mesh& mesh) {
        static_assert(keyed_mesh_type<Mesh>, "rtas::keyed_mesh_type<Mesh> not satisfied: remove a mesh without a "
                                             "key by pointer or shared_ptr");
        return mesh_access<Mesh>::key(mesh);
    }
    // Removes by mesh (key_of names its entry).
    template <class MeshRef, class Retire>
    blas_handle remove(const MeshRef& mesh, Retire&& retire) {
        const std::optional<std::uint64_t> key = key_of(mesh);
        return key ? remove_key(*key, retire) : blas_handle{};
    }
    // Removes every entry whose captured buffer handles include buffer. O(total captured buffers). Returns the count.
    template <class Retire>
    std::size_t remove_by_buffer(std::uint64_t buffer, Retire&& retire) {
        std::size_t n = 0;
        for (std::uint32_t i = 0; i < slots_.size(); ++i) {
            if (!slots_[i].live) continue;
            for (std::uint64_t b : slots_[i].e.buffers) {
                if (b == buffer) {
                    remove_slot(i, retire);
                    ++n;
                    break;
                }
            }
        }
        return n;
    }
    // Removes every entry (payloads to retire); every handle becomes stale.
    template <class Retire>
    void clear(Retire&& retire) {
        for (std::uint32_t i = 0; i < slots_.size(); ++i)
            if (slots_[i].live) remove_slot(i, retire);
    }

    // Removes every entry whose shared_ptr owner has died (payloads to retire, handles stale): built entries of
    // dead meshes would otherwise live forever under keep_all_policy, queued ones would wait for a build that must
    // never happen. O(entries) when any entry has an owner, O(1) otherwise; allocation-free. Returns the count.
    template <class Retire>
    std::size_t collect_expired(Retire&& retire) {
        if (owned_ == 0) return 0;
        std::size_t n = 0;
        for (std::uint32_t i = 0; i < slots_.size(); ++i) {
            if (slots_[i].live && owner_expired(slots_[i])) {
                remove_slot(i, retire);
                ++n;
            }
        }
        return n;
    }

    // ---- frame --------------------------------------------------------------------------------------------------
    // Starts `frame`, given that every frame <= completed_frame has completed on the GPU; runs the policy. Entries
    // with last_used > completed_frame are pinned (a TLAS in flight references them) and never evicted; so are
    // entries not ready (their build is in flight). Evicted payloads go to retire. Returns the number evicted.
    template <class Retire>
    std::size_t begin_frame(std::uint64_t frame, std::uint64_t completed_frame, Retire&& retire) {
        frame_ = frame;
        completed_ = completed_frame;
        std::size_t evicted = 0;
        std::uint32_t i = lru_tail_;
        while (i != npos && policy_.wants_eviction(frame_info())) {
            const std::uint32_t newer = slots_[i].newer;
            const entry_type& e = slots_[i].e;
            if (e.last_used > completed_frame) break; // pinned, and so is everything newer
            if (is_ready(e.state)) {
                if (!policy_.may_evict(frame_info(), policy_entry{e.key, e.bytes, e.last_used, e.deformable})) break;
                remove_slot(i, retire);
                ++evicted;
            }
            i = newer;
        }
        return evicted;
    }

    // ---- observers ----------------------------------------------------------------------------------------------
    policy_frame frame_info() const noexcept { return {frame_, completed_, resident_, map_.size()}; }
    Policy& policy() noexcept { return policy_; }
    const Policy& policy() const noexcept { return policy_; }
    // The validator every miss and set_surfaces goes through.
    const surface_validator& validator() const noexcept { return validator_; }
    // Replaces the device limits for later requests (entries already cached are not re-checked).
    void set_surface_limits(const surface_limits& limits) noexcept { validator_ = surface_validator(limits); }

private:
    // An entry found under a request's key must have been captured from the same mesh type.
    result<void> check_hit(std::uint32_t i, const void* type) const {
        const entry_type& e = slots_[i].e;
        if (e.type == type) return {};
        RTAS_ASSERT(false, "rtas::blas_cache: one key used by two mesh types (keys are shared across types)");
        return make_error(errc::invalid_argument, e.name() + ": the key already names a mesh of another type "
                                                             "(keys are one namespace across mesh types)");
    }

    template <class Mesh>
    result<blas_lookup> request_impl(const Mesh& mesh, std::uint64_t key, std::weak_ptr<const void>* owner,
                                     std::uint64_t frame) {
        const std::uint32_t found = map_.find(key);
        if (found != detail::flat_u64_map::npos) {
            if (result<void> h = check_hit(found, &detail::mesh_type_tag<Mesh>); !h) return std::move(h).error();
            RTAS_ASSERT(detail::geometry_hash(mesh, slots_[found].e.deformable) == slots_[found].e.geometry_hash,
                        "rtas::blas_cache: a key arrived again with different geometry (remove it first)");
            touch_slot(found, frame);
            return answer(found, false);
        }
        // Validate before touching any state.
        captured_mesh c;
        c.key = key;
        c.by_pointer = owner != nullptr;
        if (result<void> v = detail::check_mesh(mesh, c.name(), capture_rules()); !v) return std::move(v).error();
        // The capture reuses the free slot's vectors; a bad_alloc leaves the slot free and the cache as it was.
        const std::uint32_t i = reserve_slot();
        c.surfaces = std::move(slots_[i].e.surfaces);
        c.buffers = std::move(slots_[i].e.buffers);
        c.debug_name = std::move(slots_[i].e.debug_name);
        detail::capture_into(mesh, c);
        if (owner) c.owner = std::move(*owner);
        return commit(i, std::move(c), frame);
    }

    blas_cache_create_info info_;
    Policy policy_;
    surface_validator validator_;
};

} // namespace rtas

#endif // RTAS_BLAS_CACHE_HPP
