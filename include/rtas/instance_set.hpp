#ifndef RTAS_INSTANCE_SET_HPP
#define RTAS_INSTANCE_SET_HPP

// Retained TLAS instances: the engine adds a placement once and changes it by handle; a frame costs what changed,
// not what exists. Makes no Vulkan calls: the Vulkan layer uploads what collect() answers and builds what it decides.
//
// Records. One dense array of 64-byte instance records (rtas::instance_record, bit-for-bit
// VkAccelerationStructureInstanceKHR), the TLAS's instance buffer as it must be. Every live instance owns one slot;
// its slot does not move between rebuilds, so a TLAS update sees the same instance at the same index. A slot whose
// instance was removed (dead) or whose mesh has no ready BLAS (waiting: not ready yet, evicted, removed, failed) holds
// a hole record: mask 0, the transform collapsed to a point at the instance's translation, and the BLAS address
// hole_address. Holes stay in place until the next rebuild, which compacts the dead ones away and re-establishes
// spatial order (Morton code of the translations, rtas/detail/morton.hpp); waiting instances keep a hole slot. Spatial
// order is established only at rebuilds, never by a per-frame sort. A new instance takes a dead slot when one is
// free (so churn needs no rebuild), otherwise a slot past the built count (which forces the next rebuild).
//
// Why holes look like this. An update must describe the same number of instances as the build it refits
// (VUID-vkCmdBuildAccelerationStructuresKHR-primitiveCount-03769), and must not turn an active instance inactive or
// back (VUID-vkCmdBuildAccelerationStructuresKHR-pInfos-03663, -03664); an instance is inactive exactly when its
// BLAS address is 0. A degenerate instance -- one whose BLAS has no active primitive -- may change state in an update
// (spec, "Degenerate Primitives and Instances"). So the Vulkan layer should build one empty BLAS (a triangle geometry
// with primitiveCount 0), keep it alive as long as the set, and pass its address as hole_address: holes are then
// degenerate, invisible (mask 0) and never reference a freed BLAS, and removes, evictions and BLAS arrivals all stay
// updates. With hole_address 0 holes are inactive and every slot that changes between active and inactive since the
// last build forces a rebuild (build_reason::activity_changed).
//
// Upload: one persistent instance buffer, updated by copy regions. The Vulkan layer keeps one device-local buffer
// holding the whole array (the TLAS is built from it) and one staging segment per frame in flight. Per frame,
// collect(frame) answers the records that changed since the previous collect as sorted, coalesced index runs
// (record_range); stage() writes exactly those records, run after run, into the frame's staging segment; the layer
// records one VkBufferCopy per run (staging -> device buffer, after an AS-build -> transfer barrier that orders the
// copy after the previous frame's build read the buffer) and then the build. Upload bytes are exactly 64 x changed
// records, whatever the number of frames in flight: a TLAS does not read its instance buffer after its build, so
// one device buffer serves every frame (docs/ARCHITECTURE.md compares per-frame buffers). A rebuild rewrites
// every slot (compaction and spatial order move instances), so its plan is the whole array.
//
// Mesh events. The set keeps a mesh -> instances index (an intrusive list per mesh): on_blas_ready (the BLAS was
// built, or its address changed by compaction or a refit's rebuild) rewrites every instance of that mesh with the
// address; on_blas_gone (evicted, removed, failed) turns them into holes that frame. Cost per event: O(instances of
// that mesh); on_blas_refit (a refit in place kept the address) marks them changed, so the TLAS is refit over the
// BLAS's new bounds. The engine never touches instances for these.
//
// Build decision. collect() also answers what the TLAS needs this frame (rtas::decide, rtas/instance_decision.hpp):
// none, update or rebuild, with its reason. The Vulkan layer must follow it: after a rebuild the slots have moved.
//
// Where a transform lives. An active record's transform is its instance's, so a move writes only the record and its
// slot's refit state, and a pass over the slots in slot order (set_all_transforms, a large set_transforms) reads and
// writes the set's memory sequentially, reading the caller's transforms through the slots' owners. A waiting
// instance's record is a point, so its node keeps its whole transform until its mesh is ready.
//
// Costs. add / remove / set_transform / set_fields: O(1); set_transforms moves many at once (pair by pair with
// their memory prefetched, or staged by slot and applied in slot order for a batch of at least slots() / 8);
// set_all_transforms moves every instance in one pass in slot order, for frames where most move.
// collect: O(changed records + slots / 4096) (a two-level dirty bitmap, scanned in index order, so no sort);
// O(slots) only when it rebuilds. No host allocation once the capacities have reached their peak (reserve()
// sets them up front); add, on_blas_ready for a new mesh and a rebuild may allocate. Errors leave the set as it
// was. Not thread-safe: one owner thread.
//
// Parts: rtas/instance_types.hpp (handles' values, placement, plan, stats), rtas/instance_decision.hpp,
// detail/instance_slots.hpp (records, dirty runs, rebuild), detail/instance_meshes.hpp (mesh -> instances).

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "rtas/aabb.hpp"
#include "rtas/config.hpp"
#include "rtas/detail/dirty_bitmap.hpp"
#include "rtas/detail/instance_meshes.hpp"
#include "rtas/detail/instance_slots.hpp"
#include "rtas/detail/prefetch.hpp"
#include "rtas/detail/spatial_order.hpp"
#include "rtas/fwd.hpp"
#include "rtas/handle.hpp"
#include "rtas/instance_decision.hpp"
#include "rtas/instance_record.hpp"
#include "rtas/instance_types.hpp"
#include "rtas/result.hpp"
#include "rtas/traits.hpp"

namespace rtas {

// basic_instance_set<MeshKey>: see the header comment. MeshKey names a mesh as the BLAS cache does (its 64-bit key,
// or a blas_handle). Move-only.
template <class MeshKey = std::uint64_t>
class basic_instance_set {
    static_assert(detail::instance_mesh_key<MeshKey>,
                  "rtas::basic_instance_set<MeshKey>: MeshKey must be an unsigned integer key (mesh_traits::key, "
                  "blas_cache::pointer_key) or rtas::blas_handle");

public:
    using mesh_key = MeshKey;
    using placement = basic_placement<MeshKey>;

    explicit basic_instance_set(const instance_set_create_info& info = {}) : info_(info) { reserve(info.initial_capacity); }
    basic_instance_set(const basic_instance_set&) = delete;
    basic_instance_set& operator=(const basic_instance_set&) = delete;
    basic_instance_set(basic_instance_set&&) noexcept = default;
    basic_instance_set& operator=(basic_instance_set&&) noexcept = default;

    // Capacity for n instances (and slots) without further allocation by add / remove / collect.
    void reserve(std::size_t n) {
        nodes_.reserve(n);
        handles_.reserve(n);
        free_nodes_.reserve(n);
        slots_.reserve(n);
        meshes_.reserve(n);
    }

    // ---- instances --------------------------------------------------------------------------------------------
    // Adds a placement; its record is active once its mesh's BLAS is ready (on_blas_ready), a hole until then.
    // Errors, nothing added: errc::non_finite_transform, errc::out_of_range (a field too wide),
    // errc::capacity_exceeded (2^32 - 1 instances). O(1) amortised.
    result<instance_handle> add(const placement& p) { return add_impl(p, nullptr); }
    // Adds a placement and tells the set its mesh's state at once: the mesh's BLAS is ready at mesh.address
    // (0: not ready) and mesh.bounds is its object-space box (empty: keep what the set knows; a NaN or infinite
    // bound: unknown, as set_mesh_bounds takes it). The same as set_mesh_bounds, then on_blas_ready or on_blas_gone,
    // then add(p), but all or nothing: on an error (add's) neither the instance nor the mesh's entry is made or
    // changed. O(1) amortised, plus O(instances of the mesh) when its state changed (they are rewritten, as
    // on_blas_ready does).
    result<instance_handle> add(const placement& p, const instance_mesh_state& mesh) { return add_impl(p, &mesh); }

    // Removes an instance: its slot becomes a dead hole this frame; the handle is stale from now on (forever: a handle
    // index whose generations are used up is never reused, detail::advance_generation). O(1).
    result<void> remove(instance_handle h) {
        if (!live(h)) return stale("remove");
        node& nd = nodes_[h.index];
        meshes_.unlink(nodes_, h.index);
        nd.live = false;
        handles_[h.index] = instance_handle{};
        if (detail::advance_generation(nd.generation)) free_nodes_.push_back(h.index); // capacity reserved by add
        --live_;
        slots_.release(nd.slot, source());
        meshes_.release_if_unused(nd.mesh);
        return {};
    }

    // Removes every instance of `mesh`, as remove() each (their handles go stale); returns how many. An unknown mesh
    // removes nothing. O(instances of the mesh); allocation-free.
    std::size_t remove_mesh(const MeshKey& mesh) {
        std::size_t n = 0;
        for (;;) {
            const std::uint32_t m = meshes_.find(detail::mesh_key_bits(mesh));
            if (m == npos || meshes_[m].instances == 0) return n;
            const std::uint32_t i = meshes_[m].first;
            (void)remove(handles_[i]); // live: it is on the mesh's list
            ++n;
        }
    }

    // Moves an instance. Errors, nothing changed: errc::stale_handle, errc::non_finite_transform. O(1);
    // allocation-free. Setting the transform it already has changes nothing.
    result<void> set_transform(instance_handle h, const transform3x4& t) {
        if (!live(h)) return stale("set_transform");
        if (!detail::finite(t)) return make_error(errc::non_finite_transform, "instance_set::set_transform: transform holds "
                                                                      "NaN or infinity");
        double growth = 0;
        move(nodes_[h.index], t, growth);
        slots_.add_growth(growth);
        return {};
    }

    // Moves many instances: as set_transform for each (handle, transform) pair in order (a handle given twice ends
    // at its last transform). Validates every pair first: errc::invalid_argument (spans of different sizes),
    // errc::stale_handle, errc::non_finite_transform leave the set unchanged. A small batch is applied pair by pair
    // with the memory of later pairs prefetched (a frame's movers are usually spread over the whole set, so each
    // one would otherwise wait for its node, record and slot state in turn); a batch of at least slots() / 8
    // pairs is staged by slot and applied in one pass in slot order, as set_all_transforms does, so that the set's
    // memory is written sequentially. O(pairs), and O(slots()) for a large batch; allocation-free.
    result<void> set_transforms(std::span<const instance_handle> hs, std::span<const transform3x4> ts) {
        if (hs.size() != ts.size())
            return make_error(errc::invalid_argument, "instance_set::set_transforms: " + std::to_string(hs.size()) +
                                                          " handles, " + std::to_string(ts.size()) + " transforms");
        const std::size_t k = hs.size();
        // (Staged indices are 32-bit: a batch of 2^32 - 1 pairs or more goes pair by pair.)
        const bool in_slot_order = k != 0 && k < npos && k * slot_order_batch >= slots_.slots();
        for (std::size_t i = 0; i < k; ++i) {
            if (i + prefetch_distance < k && hs[i + prefetch_distance].index < nodes_.size())
                detail::prefetch(&nodes_[hs[i + prefetch_distance].index]);
            std::optional<error> e;
            if (!live(hs[i])) e = stale("set_transforms");
            else if (!detail::finite(ts[i]))
                e = make_error(errc::non_finite_transform, "instance_set::set_transforms: transform " +
                                                               std::to_string(i) + " holds NaN or infinity");
            if (e) {
                if (in_slot_order)
                    for (std::size_t j = 0; j < i; ++j) slots_.unstage(nodes_[hs[j].index].slot);
                return std::move(*e);
            }
            if (in_slot_order) slots_.stage(nodes_[hs[i].index].slot, static_cast<std::uint32_t>(i));
        }
        if (in_slot_order) {
            slots_.add_growth(slots_.move_staged(ts, source()));
            return {};
        }
        double growth = 0;
        for (std::size_t i = 0; i < k; ++i) {
            if (i + prefetch_distance < k) {
                slots_.prefetch(nodes_[hs[i + prefetch_distance].index].slot);
            }
            move(nodes_[hs[i].index], ts[i], growth);
        }
        slots_.add_growth(growth);
        return {};
    }

    // Moves every live instance at once: ts[i] is the transform of the instance whose handle has index i (handles()
    // answers the live handle at each index; an entry at an index with no live instance is ignored). For frames
    // where most instances move: one pass over the slots in slot order (each slot keeps its owner's transform
    // beside its record), reading ts through the slots' owners, with no handle to check per instance; the set's
    // own memory is read and written sequentially, ts is read in slot order (its entries read ahead).
    // ts.size() must be handles().size(). Errors, nothing changed: errc::invalid_argument (another size),
    // errc::non_finite_transform (a live instance's transform holds NaN or infinity; the message names its index).
    // Setting the transforms they already have changes nothing. O(handles().size() + slots()); allocation-free.
    result<void> set_all_transforms(std::span<const transform3x4> ts) {
        const std::size_t k = nodes_.size();
        if (ts.size() != k)
            return make_error(errc::invalid_argument, "instance_set::set_all_transforms: " + std::to_string(ts.size()) +
                                                          " transforms for " + std::to_string(k) +
                                                          " handle indices (handles().size())");
        // One branch-free pass over every entry; live indices are looked at only when some entry is not finite.
        if (!detail::all_finite(ts))
            for (std::size_t i = 0; i < k; ++i)
                if (handles_[i].valid() && !detail::finite(ts[i]))
                    return make_error(errc::non_finite_transform, "instance_set::set_all_transforms: transform " +
                                                                      std::to_string(i) + " holds NaN or infinity");
        slots_.add_growth(slots_.move_all(ts, source()));
        return {};
    }
    // Per handle index, the live instance's handle, or an invalid one (valid() false) where none lives: the indices
    // set_all_transforms reads its span by. Grows with add (an index freed by remove is reused by a later add);
    // valid until the next add.
    std::span<const instance_handle> handles() const noexcept { return {handles_.data(), handles_.size()}; }

    // Changes an instance's mask, flags, custom index and SBT offset. Errors, nothing changed: errc::stale_handle,
    // errc::out_of_range. O(1); allocation-free.
    result<void> set_fields(instance_handle h, const instance_fields& f) {
        if (!live(h)) return stale("set_fields");
        if (auto e = check(transform_of(nodes_[h.index]), f, "set_fields")) return std::move(*e);
        node& nd = nodes_[h.index];
        if (nd.fields == f) return {};
        nd.fields = f;
        slots_.write(nd.slot, source());
        return {};
    }

    // The placement behind a handle (errc::stale_handle for a stale one).
    result<placement> get(instance_handle h) const {
        if (!live(h)) return stale("get");
        const node& nd = nodes_[h.index];
        return placement{meshes_[nd.mesh].key, transform_of(nd), nd.fields};
    }
    bool contains(instance_handle h) const noexcept { return live(h); }
    // What add() checks of a placement before it takes it (errc::non_finite_transform, errc::out_of_range), for a
    // caller that must know before it commits to something else (the manager requests the mesh's BLAS).
    static result<void> check_placement(const transform3x4& t, const instance_fields& f) {
        if (auto e = check(t, f, "add")) return std::move(*e);
        return {};
    }
    // The slot (record index) an instance occupies now; it changes only at a rebuild. npos-like 0xFFFFFFFF if stale.
    std::uint32_t slot_of(instance_handle h) const noexcept { return live(h) ? nodes_[h.index].slot : npos; }

    // ---- mesh events ------------------------------------------------------------------------------------------
    // The BLAS of `mesh` is ready at `address`: built, or its address changed (compaction, a refit's rebuild).
    // Every instance of the mesh is rewritten with it (and becomes active). local_bounds: the mesh's object-space
    // box, for the refit-quality rule; none keeps what the set knows (set_mesh_bounds or an earlier call). An empty
    // box, or one with a NaN or infinite bound (an unbounded mesh's {-inf, +inf}), is unknown: its instances count
    // as points at their translation. A new box at the same address re-measures its instances' growth at once (their
    // records are unchanged: nothing is uploaded). Errors: errc::invalid_argument for address 0. O(instances of the
    // mesh); allocates only for a mesh with no instance yet (its entry remembers the address for later adds).
    result<void> on_blas_ready(const MeshKey& mesh, std::uint64_t address, std::optional<aabb> local_bounds = std::nullopt) {
        if (address == 0) return make_error(errc::invalid_argument, "instance_set::on_blas_ready: BLAS address 0");
        const std::uint32_t m = mesh_entry(mesh);
        set_mesh_state(m, address, local_bounds ? *local_bounds : meshes_[m].bounds, /*rebox=*/true);
        return {};
    }
    // The mesh's object-space box, known apart from its BLAS (the manager passes mesh_traits::bounds when an
    // instance is added): the refit-quality rule measures its instances' boxes with it from then on (at their next
    // move or rebuild; their records hold no box, so nothing is uploaded). A box with a NaN or infinite bound is
    // unknown, as an empty one is. O(1); allocates only for a mesh the set does not know yet.
    void set_mesh_bounds(const MeshKey& mesh, const aabb& local_bounds) { meshes_[mesh_entry(mesh)].set_bounds(local_bounds); }
    // The BLAS of `mesh` is gone (evicted, removed, failed): its instances become holes this frame and never
    // reference the freed BLAS. An unknown mesh is not an error (nothing references it). O(instances of the mesh);
    // allocation-free.
    void on_blas_gone(const MeshKey& mesh) noexcept {
        const std::uint32_t m = meshes_.find(detail::mesh_key_bits(mesh));
        if (m == npos) return;
        if (!meshes_[m].ready) return;
        set_mesh_state(m, 0, meshes_[m].bounds, /*rebox=*/false);
        meshes_.release_if_unused(m);
    }
    // The BLAS of `mesh` changed in place (a refit that kept its address): the records are unchanged, but the TLAS
    // must be refit over the BLAS's new bounds, so the mesh's active instances count as changed (uploaded again;
    // the next collect is at least an update). A mesh that is not ready is ignored. O(instances of the mesh);
    // allocation-free.
    void on_blas_refit(const MeshKey& mesh) noexcept {
        const std::uint32_t m = meshes_.find(detail::mesh_key_bits(mesh));
        if (m == npos || !meshes_[m].ready || meshes_[m].instances == 0) return;
        meshes_.for_each_instance(nodes_, m, [&](std::uint32_t n) { slots_.mark_dirty(nodes_[n].slot); });
        ++stats_.mesh_events;
    }
    // Whether the set holds `mesh` as ready, and the instances that use it.
    bool mesh_ready(const MeshKey& mesh) const noexcept {
        const std::uint32_t m = meshes_.find(detail::mesh_key_bits(mesh));
        return m != npos && meshes_[m].ready;
    }
    std::uint32_t mesh_instances(const MeshKey& mesh) const noexcept {
        const std::uint32_t m = meshes_.find(detail::mesh_key_bits(mesh));
        return m == npos ? 0 : meshes_[m].instances;
    }

    // ---- frame ------------------------------------------------------------------------------------------------
    // Closes `frame`'s changes: decides the build (rtas::decide), rebuilds the slot layout when it says rebuild
    // (dead holes compacted, Morton order), and answers the runs of records the persistent instance buffer must
    // receive: every record changed since the previous collect (all of them after a rebuild). Then stage() them
    // into this frame's staging segment. Errors, nothing changed: errc::out_of_order when frame is not after the
    // previous collect's. O(changed + slots / 4096); O(slots) when it rebuilds. Allocation-free except for a
    // rebuild past the peak.
    result<upload_plan> collect(std::uint64_t frame) {
        return slots_.collect(frame, info_.policy, info_.hole_address == 0, stats_, source());
    }

    // Writes the records of the last collect's runs, run after run, into out (the frame's staging segment; mapped
    // memory is only written, sequentially). Returns the records written; out must hold upload_plan::records
    // (asserted; fewer are written otherwise). Call before the set next changes. Allocation-free.
    std::size_t stage(std::span<instance_record> out) const noexcept { return slots_.stage(out); }

    // The frame last collected will never be submitted (the engine dropped its command buffer): the persistent
    // buffer did not receive its runs and its TLAS was never built, so the next collect rebuilds and uploads every
    // record. Call it from the same place as the frame contract's abandon.
    void abandon() noexcept { slots_.request_rebuild(); }
    // The next collect rebuilds (the Vulkan layer's own reason, e.g. its TLAS was lost), uploading every record.
    void request_rebuild() noexcept { slots_.request_rebuild(); }
    // The persistent buffer lost its contents (reallocated without a copy): the next collect uploads every record.
    void request_full_upload() noexcept { slots_.mark_all_dirty(); }

    // Replaces the policy for later collects.
    void set_policy(const update_policy& p) noexcept { info_.policy = p; }
    // Replaces hole_address; every hole record is rewritten (O(slots)).
    void set_hole_address(std::uint64_t address) noexcept {
        info_.hole_address = address;
        slots_.write_all(source());
    }

    // ---- observers --------------------------------------------------------------------------------------------
    // The record array, [0, slots()): what the persistent instance buffer holds once every plan has been copied.
    std::span<const instance_record> records() const noexcept { return slots_.records(); }
    std::uint32_t slots() const noexcept { return slots_.slots(); }
    std::size_t size() const noexcept { return live_; } // live instances
    bool empty() const noexcept { return live_ == 0; }
    std::uint32_t built_slots() const noexcept { return slots_.built_slots(); }
    std::size_t dirty_records() const noexcept { return slots_.dirty_records(); }
    // What rtas::decide reads now.
    instance_set_status status() const noexcept { return slots_.status(info_.hole_address == 0); }
    // The decision the next collect would take if nothing else changes.
    build_decision next_decision() const noexcept { return decide(info_.policy, status()); }
    const upload_plan& last_plan() const noexcept { return slots_.last_plan(); }
    const instance_set_stats& stats() const noexcept { return stats_; }
    const instance_set_create_info& info() const noexcept { return info_; }

private:
    static constexpr std::uint32_t npos = 0xFFFFFFFFu;
    static_assert(npos == detail::instance_slots::npos && npos == detail::instance_meshes<MeshKey>::npos);
    // Pairs ahead that set_transforms prefetches.
    static constexpr std::size_t prefetch_distance = 16;
    // set_transforms applies a batch of at least slots() / slot_order_batch pairs in slot order.
    static constexpr std::size_t slot_order_batch = 8;

    // An instance by handle index. Its transform is its record's while its mesh is ready (a pass in slot order then
    // never reads the node); while it waits (its record a hole, a point) the node keeps it, last so that the rest
    // shares a cache line more often.
    struct node {
        instance_fields fields{};
        std::uint32_t mesh = npos;
        std::uint32_t slot = npos;
        std::uint32_t prev = npos; // the mesh's instance list
        std::uint32_t next = npos;
        std::uint32_t generation = 0;
        bool live = false;
        transform3x4 transform = identity_transform; // while its mesh is not ready
    };

    // What a slot must hold, as detail::instance_slots asks for it (its Source).
    struct record_source {
        basic_instance_set& set;

        // No instance, or its mesh has no ready BLAS.
        bool hole(std::uint32_t n) const noexcept { return n == npos || !set.meshes_[set.nodes_[n].mesh].ready; }
        instance_record record(std::uint32_t n, const transform3x4& t) const noexcept {
            instance_record r{};
            if (!hole(n)) {
                const node& nd = set.nodes_[n];
                r.transform = t;
                put_fields(r, detail::fields_word(nd.fields.custom_index, nd.fields.mask, nd.fields.sbt_offset,
                                                  nd.fields.flags));
                r.blas_address = set.meshes_[nd.mesh].address;
            } else {
                // A hole: a point at the translation (a removed one keeps its last), invisible to every ray.
                r.transform = detail::hole_transform(t);
                put_fields(r, 0);
                r.blas_address = set.info_.hole_address;
            }
            return r;
        }
        // The mesh's object-space box; none (the origin) for a hole (it counts as its translation point).
        detail::centred_box bounds(std::uint32_t n) const noexcept {
            return hole(n) ? detail::centred_box{} : set.meshes_[set.nodes_[n].mesh].box;
        }
        const transform3x4& transform(std::uint32_t n, const instance_record& now) const noexcept {
            return n == npos || set.meshes_[set.nodes_[n].mesh].ready ? now.transform : set.nodes_[n].transform;
        }
        bool hold(std::uint32_t n, const transform3x4& t) const noexcept { return hold_transform(set.nodes_[n], t); }
        bool mesh_ready(std::uint32_t m) const noexcept { return set.meshes_[m].ready; }
        const detail::centred_box& mesh_box(std::uint32_t m) const noexcept { return set.meshes_[m].box; }
        void moved(std::uint32_t n, std::uint32_t slot) const noexcept { set.nodes_[n].slot = slot; }

        // The four bit-fields as one 8-byte store, as the packer writes them (instance_record.hpp pins the layout).
        // Values were range-checked at add / set_fields.
        static void put_fields(instance_record& r, std::uint64_t word) noexcept {
            std::memcpy(reinterpret_cast<unsigned char*>(&r) + offsetof(instance_record, blas_address) - sizeof word,
                        &word, sizeof word);
        }
    };
    record_source source() noexcept { return {*this}; }
    // A live instance's transform: its record's while its mesh is ready, else the node's.
    const transform3x4& transform_of(const node& nd) const noexcept {
        return meshes_[nd.mesh].ready ? slots_.records()[nd.slot].transform : nd.transform;
    }

    bool live(instance_handle h) const noexcept { return detail::names_live_slot(nodes_, h); }
    static error stale(const char* what) {
        return make_error(errc::stale_handle, std::string("instance_set::") + what + ": stale instance handle");
    }
    static std::optional<error> check(const transform3x4& t, const instance_fields& f, const char* what) {
        if (!detail::finite(t))
            return make_error(errc::non_finite_transform, std::string("instance_set::") + what +
                                                              ": transform holds NaN or infinity");
        if (!detail::fields_in_range(f.custom_index, f.mask, f.sbt_offset, f.flags))
            return make_error(errc::out_of_range, std::string("instance_set::") + what + ": custom index " +
                                                      std::to_string(f.custom_index) + ", SBT offset " +
                                                      std::to_string(f.sbt_offset) + ", mask " + std::to_string(f.mask) +
                                                      ", flags " + std::to_string(f.flags) +
                                                      " (custom index and SBT offset have 24 bits, mask and flags 8)");
        return std::nullopt;
    }

    // The mesh's entry, made when the set does not know it yet.
    std::uint32_t mesh_entry(const MeshKey& mesh) {
        const std::uint64_t bits = detail::mesh_key_bits(mesh);
        std::uint32_t m = meshes_.find(bits);
        if (m == npos) {
            meshes_.reserve_one();
            m = meshes_.add(mesh, bits);
        }
        return m;
    }
    // Node nd (live) moves to t: its record's transform and its slot's refit-quality state follow; the change of
    // the summed growth is added to `growth` (the caller hands it to the slots once per call).
    void move(node& nd, const transform3x4& t, double& growth) noexcept {
        const auto& me = meshes_[nd.mesh];
        if (!me.ready && !hold_transform(nd, t)) return;
        slots_.move(nd.slot, t, !me.ready, me.box, growth);
    }
    // A waiting node (its mesh not ready) keeps its transform: false when it already is at t, else it now is.
    static bool hold_transform(node& nd, const transform3x4& t) noexcept {
        if (std::memcmp(&nd.transform, &t, sizeof t) == 0) return false;
        nd.transform = t;
        return true;
    }

    // add(p) and add(p, mesh): allocate first (every container that may grow), commit when nothing can fail.
    result<instance_handle> add_impl(const placement& p, const instance_mesh_state* mesh) {
        if (auto e = check(p.transform, p.fields, "add")) return std::move(*e);
        if (nodes_.size() == npos && free_nodes_.empty())
            return make_error(errc::capacity_exceeded, "instance_set::add: too many instances");
        const bool new_node = free_nodes_.empty();
        if (new_node) {
            detail::room_for_one(nodes_, nodes_.size());
            detail::room_for_one(handles_, nodes_.size());
            detail::room_for_one(free_nodes_, nodes_.size()); // remove() pushes without allocating
        }
        if (slots_.needs_new_slot()) slots_.reserve(std::size_t(slots_.slots()) + 1);
        const std::uint64_t bits = detail::mesh_key_bits(p.mesh);
        std::uint32_t m = meshes_.find(bits);
        if (m == npos) meshes_.reserve_one();
        // Commit: nothing below allocates or fails.
        if (m == npos) m = meshes_.add(p.mesh, bits);
        if (mesh != nullptr) apply_mesh_state(m, *mesh);
        std::uint32_t n;
        if (new_node) {
            nodes_.emplace_back();
            handles_.emplace_back();
            n = static_cast<std::uint32_t>(nodes_.size() - 1);
        } else {
            n = free_nodes_.back();
            free_nodes_.pop_back();
        }
        node& nd = nodes_[n];
        nd.fields = p.fields;
        nd.mesh = m;
        nd.transform = p.transform;
        nd.slot = slots_.take(n, m);
        nd.live = true;
        handles_[n] = instance_handle{n, nd.generation};
        meshes_.link(nodes_, n, m);
        slots_.write(nd.slot, p.transform, source());
        ++live_;
        return handles_[n];
    }
    // The mesh's state as add(p, mesh) was told it: on_blas_ready / on_blas_gone without their lookups.
    void apply_mesh_state(std::uint32_t m, const instance_mesh_state& ms) noexcept {
        set_mesh_state(m, ms.address, ms.bounds.empty() ? meshes_[m].bounds : ms.bounds, /*rebox=*/false);
    }
    // Mesh m's BLAS is at `address` (0: none ready) and its object-space box is `given` (not detail::known: unknown,
    // stored as empty). When its readiness or its address changed, its instances are rewritten (one mesh event),
    // their refit growth measured with the new box; when only the box changed, their records stay as they are, and
    // their growth is measured with the new box now if `rebox` (one mesh event), else at their next move or rebuild.
    void set_mesh_state(std::uint32_t m, std::uint64_t address, const aabb& given, bool rebox) noexcept {
        auto& me = meshes_[m];
        const aabb bounds = detail::known_or_empty(given);
        const bool ready = address != 0;
        const bool blas_changed = me.ready != ready || me.address != address;
        const bool box_changed = std::memcmp(&me.bounds, &bounds, sizeof(aabb)) != 0;
        if (!blas_changed && !box_changed) return;
        // While the records change, each instance's transform is in its node (the records may turn into points).
        if (blas_changed && me.ready)
            meshes_.for_each_instance(nodes_, m, [&](std::uint32_t n) {
                nodes_[n].transform = slots_.records()[nodes_[n].slot].transform;
            });
        me.ready = ready;
        me.address = address;
        me.set_bounds(bounds);
        if (blas_changed) {
            meshes_.for_each_instance(nodes_, m, [&](std::uint32_t n) {
                slots_.write(nodes_[n].slot, nodes_[n].transform, source());
            });
            ++stats_.mesh_events;
        } else if (rebox) {
            meshes_.for_each_instance(nodes_, m, [&](std::uint32_t n) { slots_.remeasure(nodes_[n].slot, source()); });
            ++stats_.mesh_events;
        }
    }

    instance_set_create_info info_;
    std::vector<node> nodes_;                 // by handle index
    std::vector<instance_handle> handles_;    // by handle index: the live handle, or an invalid one
    std::vector<std::uint32_t> free_nodes_;
    detail::instance_meshes<MeshKey> meshes_; // mesh key -> its ready address, box and instance list
    detail::instance_slots slots_;            // records, dirty runs, the decision's state
    instance_set_stats stats_{};
    std::size_t live_ = 0;
};

// The common case: meshes named by their 64-bit key.
using instance_set = basic_instance_set<>;
using placement = basic_placement<std::uint64_t>;

} // namespace rtas

#endif // RTAS_INSTANCE_SET_HPP
