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
// Retire. Every call that hands a payload back takes a `retire` callable: retire(payload), or, when it accepts
// one, retire(payload, key) with the entry's key, for a backend that tells others (e.g. retained instances) that
// the mesh's BLAS is gone.
//
// Pins. pin(h) keeps an entry out of the eviction walk (it leaves the LRU order) for users that reference its BLAS
// without requesting it each frame, such as retained instances; unpin(h, frame) puts it back as used at `frame`.
//
// States and handles: rtas/blas_entry.hpp. Eviction: rtas/blas_cache_policy.hpp.
// Per-frame path (request / find / get / touch on a cached mesh) is allocation-free.
// Exceptions: rtas throws nothing itself; std::bad_alloc from a capture (a miss) propagates with the cache unchanged.
// Not thread-safe: one owner thread.

#include <concepts>
#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "rtas/blas_cache_policy.hpp"
#include "rtas/blas_entry.hpp"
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
class basic_blas_cache {
    static_assert(std::is_move_constructible_v<Payload>, "rtas::basic_blas_cache: Payload must be movable");
    static_assert(blas_cache_policy<Policy>, "rtas::blas_cache_policy<Policy> not satisfied: needs "
                                             "wants_eviction(policy_frame) and may_evict(policy_frame, policy_entry)");

public:
    using payload_type = Payload;
    using policy_type = Policy;
    using entry_type = blas_entry<Payload>;

    explicit basic_blas_cache(const blas_cache_create_info& info = {}, Policy policy = Policy{})
        : info_(info), policy_(std::move(policy)), validator_(info.limits) {
        slots_.reserve(info.initial_capacity);
        free_.reserve(info.initial_capacity);
        map_.reserve(info.initial_capacity);
    }
    basic_blas_cache(const basic_blas_cache&) = delete;
    basic_blas_cache& operator=(const basic_blas_cache&) = delete;
    basic_blas_cache(basic_blas_cache&&) noexcept = default;
    basic_blas_cache& operator=(basic_blas_cache&&) noexcept = default;
    ~basic_blas_cache() {
        for (const slot& s : slots_) RTAS_ASSERT(!s.live || !s.e.payload, "rtas::blas_cache destroyed holding a "
                                                                           "payload; call clear(retire) first");
    }

    // ---- identity helpers (never dereference) -------------------------------------------------------------------
    // Key of a mesh without mesh_traits::key: its address. Works on freed pointers (no dereference).
    static std::uint64_t pointer_key(const void* p) noexcept { return detail::pointer_key(p); }
    // What capture_mesh checks a mesh against: this cache's limits (copy it to loader threads).
    mesh_capture_rules capture_rules() const noexcept { return {validator_, info_.max_surfaces_per_mesh}; }

    // ---- per-frame path -----------------------------------------------------------------------------------------
    // Looks the mesh up at `frame` and marks it used; on a miss validates the mesh, captures its surfaces and buffer
    // handles and creates a queued entry (queued_now = true; push it to the build queue). Bad meshes get an error
    // and leave the cache untouched. Accepts const Mesh& / const Mesh* (keyed meshes) or std::shared_ptr<Mesh>
    // (any mesh). On a shared_ptr whose address matches an entry of a different (dead) owner, that stale entry is
    // removed first, its payload going to retire (ABA). Hit: O(1), allocation-free.
    template <class Mesh, class Retire>
    result<blas_lookup> request(const std::shared_ptr<Mesh>& mesh, std::uint64_t frame, Retire&& retire) {
        return detail::visit_shared_mesh<result<blas_lookup>>(
            mesh, "request", [&](const auto& m) { return request(m, frame, retire); },
            [&](const auto& m, std::uint64_t key) {
                const std::uint32_t i = map_.find(key);
                if (i != detail::flat_u64_map::npos && !same_owner(slots_[i].owner, mesh)) remove_slot(i, retire);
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
    // since is errc::not_found, leaving the cache unchanged (a live entry at that address is another mesh).
    template <class Retire>
    result<blas_lookup> request(captured_mesh&& mesh, std::uint64_t frame, Retire&& retire) {
        if (mesh.by_pointer && mesh.owner.expired())
            return make_error(errc::not_found, mesh.name() + ": the mesh died before its capture was submitted");
        const std::uint32_t found = map_.find(mesh.key);
        if (found != detail::flat_u64_map::npos) {
            if (mesh.by_pointer && !same_owner(slots_[found].owner, mesh.owner)) {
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

    // Handle of the entry under key, or an invalid handle. O(1), allocation-free, no side effects.
    blas_handle find(std::uint64_t key) const noexcept {
        const std::uint32_t i = map_.find(key);
        return i == detail::flat_u64_map::npos ? blas_handle{} : blas_handle{i, slots_[i].generation};
    }
    // Entry of h, or nullptr if h is invalid or stale. O(1). The pointer is valid until the next non-const call.
    const entry_type* get(blas_handle h) const noexcept { return live(h) ? &slots_[h.index].e : nullptr; }
    // Whether h names a live entry.
    bool contains(blas_handle h) const noexcept { return live(h); }
    // Whether h names a live entry that still wants a build (queued) and whose mesh is alive: an entry of a
    // shared_ptr owner that died is never built (its captured addresses may point into freed buffers). The build
    // queue's liveness check, so it drops such jobs.
    bool wants_build(blas_handle h) const noexcept {
        return live(h) && slots_[h.index].e.state == blas_state::queued && !owner_expired(slots_[h.index]);
    }
    // Marks h used by a TLAS of `frame`: pins it until completed_frame >= frame. O(1).
    result<void> touch(blas_handle h, std::uint64_t frame) {
        if (!live(h)) return stale("touch");
        touch_slot(h.index, frame);
        return {};
    }

    // Pins h: the policy never evicts it, whatever its last use, until unpin(h, frame), which puts it back in the
    // LRU order as used at `frame`. Not counted: one unpin releases any number of pins. Removal still removes it.
    // Errors: errc::stale_handle. O(1), allocation-free.
    result<void> pin(blas_handle h) {
        if (!live(h)) return stale("pin");
        slot& sl = slots_[h.index];
        if (sl.pinned) return {};
        lru_unlink(h.index);
        sl.pinned = true;
        return {};
    }
    result<void> unpin(blas_handle h, std::uint64_t frame) {
        if (!live(h)) return stale("unpin");
        slot& sl = slots_[h.index];
        if (!sl.pinned) return {};
        sl.pinned = false;
        lru_push_front(h.index);
        if (frame > sl.e.last_used) sl.e.last_used = frame;
        return {};
    }
    bool pinned(blas_handle h) const noexcept { return live(h) && slots_[h.index].pinned; }

    // ---- backend transitions ------------------------------------------------------------------------------------
    // queued -> building (the backend recorded its build).
    result<void> mark_building(blas_handle h) { return transition(h, blas_state::queued, blas_state::building, "mark_building"); }
    // building -> queued (the build failed and the queue retries it).
    result<void> mark_queued(blas_handle h) { return transition(h, blas_state::building, blas_state::queued, "mark_queued"); }
    // building -> failed (the queue gave up). The entry stays (requests answer failed, failed() lists it with
    // `why`) until removed.
    result<void> mark_failed(blas_handle h, error why = {}) {
        if (auto r = transition(h, blas_state::building, blas_state::failed, "mark_failed"); !r) return r;
        slots_[h.index].e.failure = std::move(why);
        return {};
    }

    // queued|building -> built: stores the payload, its device address and its bytes. The build is GPU work of the
    // current frame (the one begin_frame started), so it counts as a use: the entry is pinned until that frame
    // completes. On error (stale handle, wrong state, address 0) payload is NOT consumed: the caller still owns it.
    result<void> mark_built(blas_handle h, Payload&& payload, std::uint64_t device_address, std::uint64_t bytes) {
        if (!live(h)) return stale("mark_built");
        entry_type& e = slots_[h.index].e;
        if (e.state != blas_state::building && e.state != blas_state::queued)
            return make_error(errc::invalid_argument, std::string("mark_built: entry is ") + to_string(e.state));
        if (device_address == 0) return make_error(errc::invalid_argument, "mark_built: device address 0");
        e.payload.emplace(std::move(payload));
        e.device_address = device_address;
        e.bytes = bytes;
        e.state = blas_state::built;
        resident_ += bytes;
        touch_slot(h.index, frame_);
        return {};
    }

    // built|compacted -> compacted (or a LOD / rebuild swap): installs the new payload, hands the old one to
    // retire; counts as a use in the current frame (the copy). On error the new payload is NOT consumed.
    template <class Retire>
    result<void> replace_payload(blas_handle h, Payload&& payload, std::uint64_t device_address, std::uint64_t bytes,
                                 Retire&& retire) {
        if (!live(h)) return stale("replace_payload");
        entry_type& e = slots_[h.index].e;
        if (!is_ready(e.state))
            return make_error(errc::not_ready, std::string("replace_payload: entry is ") + to_string(e.state));
        if (device_address == 0) return make_error(errc::invalid_argument, "replace_payload: device address 0");
        Payload old = std::move(*e.payload);
        e.payload.emplace(std::move(payload));
        resident_ = resident_ - e.bytes + bytes;
        e.bytes = bytes;
        e.device_address = device_address;
        e.state = blas_state::compacted;
        touch_slot(h.index, frame_);
        call_retire(retire, std::move(old), e.key);
        return {};
    }

    // The payload of a ready entry, for the backend to update in place (a refit's counters, a compaction swapped
    // into it). The device address and bytes the cache reports are changed only through mark_compacted or
    // set_address. nullptr when h is stale or the entry is not ready.
    Payload* payload(blas_handle h) noexcept {
        if (!live(h)) return nullptr;
        entry_type& e = slots_[h.index].e;
        return is_ready(e.state) && e.payload ? &*e.payload : nullptr;
    }

    // Replaces the captured surfaces of a queued entry (its build has not been recorded yet), e.g. a deformable mesh
    // whose vertices moved to another buffer before its first build. Same surface count required.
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

    // built|compacted -> queued: the commands that wrote the payload will never run (the engine dropped
    // the frame's command buffer). The payload goes to retire, resident bytes drop, and the entry waits for a new
    // build (push it to the build queue again). Errors (stale handle, entry not ready) leave it unchanged.
    template <class Retire>
    result<void> mark_unbuilt(blas_handle h, Retire&& retire) {
        if (!live(h)) return stale("mark_unbuilt");
        entry_type& e = slots_[h.index].e;
        if (!is_ready(e.state))
            return make_error(errc::invalid_argument, std::string("mark_unbuilt: entry is ") + to_string(e.state));
        resident_ -= e.bytes;
        e.bytes = 0;
        e.device_address = 0;
        e.state = blas_state::queued;
        if (e.payload) {
            Payload p = std::move(*e.payload);
            e.payload.reset();
            call_retire(retire, std::move(p), e.key);
        }
        return {};
    }

    // built -> compacted, after the backend swapped the compacted structure into payload(h) in place
    // (and retired the original itself). Counts as a use in the current frame (the copy).
    result<void> mark_compacted(blas_handle h, std::uint64_t device_address, std::uint64_t bytes) {
        if (!live(h)) return stale("mark_compacted");
        entry_type& e = slots_[h.index].e;
        if (e.state != blas_state::built)
            return make_error(errc::invalid_argument, std::string("mark_compacted: entry is ") + to_string(e.state));
        if (auto r = set_address(h, device_address, bytes); !r) return r;
        e.state = blas_state::compacted;
        return {};
    }

    // A ready entry's structure moved (an in-place rebuild into new storage): new address and bytes. Counts as a
    // use in the current frame. State unchanged.
    result<void> set_address(blas_handle h, std::uint64_t device_address, std::uint64_t bytes) {
        if (!live(h)) return stale("set_address");
        entry_type& e = slots_[h.index].e;
        if (!is_ready(e.state))
            return make_error(errc::not_ready, std::string("set_address: entry is ") + to_string(e.state));
        if (device_address == 0) return make_error(errc::invalid_argument, "set_address: device address 0");
        resident_ = resident_ - e.bytes + bytes;
        e.bytes = bytes;
        e.device_address = device_address;
        touch_slot(h.index, frame_);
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
    // Removes by mesh: keyed meshes by key, others by address (shared_ptr or raw pointer; a freed pointer is fine).
    template <class Mesh, class Retire>
    blas_handle remove(const std::shared_ptr<Mesh>& mesh, Retire&& retire) {
        if constexpr (keyed_mesh_type<std::remove_cv_t<Mesh>>) {
            return mesh ? remove_key(mesh_access<std::remove_cv_t<Mesh>>::key(*mesh), retire) : blas_handle{};
        } else {
            return remove_key(pointer_key(mesh.get()), retire);
        }
    }
    template <class Mesh, class Retire>
    blas_handle remove(const Mesh* mesh, Retire&& retire) {
        if constexpr (keyed_mesh_type<Mesh>) {
            return mesh ? remove_key(mesh_access<Mesh>::key(*mesh), retire) : blas_handle{};
        } else {
            return remove_key(pointer_key(mesh), retire); // no dereference: the mesh may be gone
        }
    }
    template <class Mesh, class Retire>
        requires(!std::is_pointer_v<Mesh>)
    blas_handle remove(const Mesh& mesh, Retire&& retire) {
        static_assert(keyed_mesh_type<Mesh>, "rtas::keyed_mesh_type<Mesh> not satisfied: remove a mesh without a "
                                             "key by pointer or shared_ptr");
        return remove_key(mesh_access<Mesh>::key(mesh), retire);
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
    std::size_t size() const noexcept { return map_.size(); }
    bool empty() const noexcept { return map_.empty(); }
    // Sum of bytes of ready entries.
    std::uint64_t resident_bytes() const noexcept { return resident_; }
    std::uint64_t frame() const noexcept { return frame_; }
    std::uint64_t completed_frame() const noexcept { return completed_; }
    policy_frame frame_info() const noexcept { return {frame_, completed_, resident_, map_.size()}; }
    Policy& policy() noexcept { return policy_; }
    const Policy& policy() const noexcept { return policy_; }
    // The validator every miss and set_surfaces goes through.
    const surface_validator& validator() const noexcept { return validator_; }
    // Replaces the device limits for later requests (entries already cached are not re-checked).
    void set_surface_limits(const surface_limits& limits) noexcept { validator_ = surface_validator(limits); }
    // Every entry in state failed, with its error. O(entries); allocates the answer.
    std::vector<failed_mesh> failed() const {
        std::vector<failed_mesh> out;
        for (std::uint32_t i = 0; i < slots_.size(); ++i) {
            const slot& sl = slots_[i];
            if (sl.live && sl.e.state == blas_state::failed)
                out.push_back({blas_handle{i, sl.generation}, sl.e.key, sl.e.by_pointer, sl.e.failure});
        }
        return out;
    }
    // Calls f(blas_handle, const entry_type&) for every live entry (order unspecified). f must not modify the cache.
    template <class F>
    void for_each(F&& f) const {
        for (std::uint32_t i = 0; i < slots_.size(); ++i)
            if (slots_[i].live) f(blas_handle{i, slots_[i].generation}, slots_[i].e);
    }

private:
    static constexpr std::uint32_t npos = 0xFFFFFFFFu;

    struct slot {
        entry_type e;
        std::weak_ptr<const void> owner; // pointer route only
        std::uint32_t generation = 0;
        std::uint32_t older = npos;      // LRU list: towards the tail (least recently used)
        std::uint32_t newer = npos;
        bool live = false;
        bool pinned = false;             // outside the LRU list (pin)
    };

    static bool owner_expired(const slot& s) noexcept { return s.e.by_pointer && s.owner.expired(); }

    template <class Owner>
    static bool same_owner(const std::weak_ptr<const void>& a, const Owner& b) noexcept {
        return !a.owner_before(b) && !b.owner_before(a);
    }

    bool live(blas_handle h) const noexcept {
        return h.index < slots_.size() && slots_[h.index].live && slots_[h.index].generation == h.generation;
    }
    static error stale(const char* what) { return make_error(errc::stale_handle, std::string(what) + ": stale handle"); }

    result<void> transition(blas_handle h, blas_state from, blas_state to, const char* what) {
        if (!live(h)) return stale(what);
        entry_type& e = slots_[h.index].e;
        if (e.state != from)
            return make_error(errc::invalid_argument,
                              std::string(what) + ": entry is " + to_string(e.state) + ", expected " + to_string(from));
        e.state = to;
        return {};
    }

    blas_lookup answer(std::uint32_t i, bool queued_now) const noexcept {
        const entry_type& e = slots_[i].e;
        return {blas_handle{i, slots_[i].generation}, e.state, is_ready(e.state) ? e.device_address : 0, queued_now,
                e.triangle_estimate, e.byte_estimate};
    }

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

    // Turns the reserved free slot i (reserve_slot) into the entry of c. Everything that may allocate happens
    // before the entry is committed: a bad_alloc leaves the slot free and the cache as it was.
    result<blas_lookup> commit(std::uint32_t i, captured_mesh&& c, std::uint64_t frame) {
        map_.reserve(map_.size() + 1);
        // Commit: nothing below allocates.
        free_.pop_back();
        slot& sl = slots_[i];
        entry_type& e = sl.e;
        e.key = c.key;
        e.state = blas_state::queued;
        e.surfaces = std::move(c.surfaces);
        e.buffers = std::move(c.buffers);
        e.triangle_estimate = c.triangle_estimate;
        e.byte_estimate = c.byte_estimate;
        e.bytes = 0;
        e.payload.reset();
        e.device_address = 0;
        e.last_used = frame;
        e.deformable = c.deformable;
        e.by_pointer = c.by_pointer;
        e.type = c.type;
        e.geometry_hash = c.geometry_hash;
        e.debug_name = std::move(c.debug_name);
        e.failure = error{};
        sl.owner = std::move(c.owner);
        if (e.by_pointer) ++owned_;
        sl.live = true;
        map_.insert_or_assign(e.key, i);
        lru_push_front(i);
        return answer(i, true);
    }

    // The slot the next entry takes: the back of free_, left there until the entry is committed. A new slot is
    // added to free_ first; free_ keeps capacity for every slot, so remove_slot never allocates.
    std::uint32_t reserve_slot() {
        if (free_.empty()) {
            RTAS_ASSERT(slots_.size() < npos, "rtas::blas_cache: too many entries");
            free_.reserve(slots_.size() + 1);
            slots_.emplace_back();
            free_.push_back(static_cast<std::uint32_t>(slots_.size() - 1));
        }
        return free_.back();
    }

    template <class Retire>
    void remove_slot(std::uint32_t i, Retire& retire) {
        slot& sl = slots_[i];
        RTAS_ASSERT(sl.live, "removing a dead slot");
        entry_type& e = sl.e;
        map_.erase(e.key);
        lru_unlink(i);
        if (is_ready(e.state)) resident_ -= e.bytes;
        sl.live = false;
        sl.pinned = false;
        ++sl.generation; // every handle to it is stale from now on
        if (e.by_pointer) --owned_;
        sl.owner.reset();
        e.state = blas_state::absent;
        e.surfaces.clear();
        e.buffers.clear();
        e.device_address = 0;
        e.bytes = 0;
        if (e.payload) {
            Payload p = std::move(*e.payload);
            e.payload.reset();
            free_.push_back(i);
            call_retire(retire, std::move(p), e.key);
        } else {
            free_.push_back(i);
        }
    }

    // retire(payload, key) when the callable takes the key, else retire(payload).
    template <class Retire>
    static void call_retire(Retire& retire, Payload&& p, std::uint64_t key) {
        if constexpr (std::is_invocable_v<Retire&, Payload&&, std::uint64_t>) retire(std::move(p), key);
        else retire(std::move(p));
    }

    void touch_slot(std::uint32_t i, std::uint64_t frame) {
        entry_type& e = slots_[i].e;
        if (frame > e.last_used) e.last_used = frame;
        if (slots_[i].pinned) return; // outside the LRU order until unpinned
        if (lru_head_ != i) {
            lru_unlink(i);
            lru_push_front(i);
        }
    }
    void lru_push_front(std::uint32_t i) {
        slots_[i].older = lru_head_;
        slots_[i].newer = npos;
        if (lru_head_ != npos) slots_[lru_head_].newer = i;
        lru_head_ = i;
        if (lru_tail_ == npos) lru_tail_ = i;
    }
    void lru_unlink(std::uint32_t i) {
        slot& s = slots_[i];
        if (s.older != npos) slots_[s.older].newer = s.newer;
        else if (lru_tail_ == i) lru_tail_ = s.newer;
        if (s.newer != npos) slots_[s.newer].older = s.older;
        else if (lru_head_ == i) lru_head_ = s.older;
        s.older = s.newer = npos;
    }

    blas_cache_create_info info_;
    Policy policy_;
    std::vector<slot> slots_;
    std::vector<std::uint32_t> free_;
    detail::flat_u64_map map_;
    std::uint32_t lru_head_ = npos; // most recently used
    std::uint32_t lru_tail_ = npos; // least recently used
    std::uint64_t resident_ = 0;
    std::size_t owned_ = 0; // live entries identified by shared_ptr owner
    surface_validator validator_;
    std::uint64_t frame_ = 0;
    std::uint64_t completed_ = 0;
};

} // namespace rtas

#endif // RTAS_BLAS_CACHE_HPP
