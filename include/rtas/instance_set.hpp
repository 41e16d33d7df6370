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
// one device buffer serves every frame. (The alternative, one host-visible buffer per frame in flight written
// directly, must replay into each buffer every change since that buffer was last written: F x the bytes, and a
// journal of past dirty sets that grows without bound when a slot's frames skip their build.) A rebuild rewrites
// every slot (compaction and spatial order move instances), so its plan is the whole array.
//
// Mesh events. The set keeps a mesh -> instances index (an intrusive list per mesh): on_blas_ready (the BLAS was
// built, or its address changed by compaction or a refit's rebuild) rewrites every instance of that mesh with the
// address; on_blas_gone (evicted, removed, failed) turns them into holes that frame. Cost per event: O(instances of
// that mesh); on_blas_refit (a refit in place kept the address) marks them changed, so the TLAS is refit over the
// BLAS's new bounds. The engine never touches instances for these.
//
// Build decision. collect() also answers what the TLAS needs this frame (build_decision, from the pure function
// rtas::decide over instance_set_status and update_policy): none when nothing changed since the last build (the
// previous TLAS is still exact: record nothing), a rebuild when the slot count grew past the built count, when dead
// holes exceed update_policy::max_hole_fraction of the built count, when refit quality has degraded (the summed
// growth of instance boxes since the build passes update_policy::max_growth), on request, or on the first build;
// otherwise an update. The Vulkan layer must follow it: after a rebuild decision the slots have moved.
//
// Costs. add / remove / set_transform / set_fields: O(1); set_transforms moves many at once with their memory
// prefetched. collect: O(changed records + slots / 4096) (a two-level dirty bitmap, scanned in index order, so no
// sort); O(slots) only when it rebuilds. No host allocation once the capacities have reached their peak (reserve()
// sets them up front); add, on_blas_ready for a new mesh and a rebuild may allocate. Errors leave the set as it
// was. Not thread-safe: one owner thread.

#include <algorithm>
#include <bit>
#include <concepts>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <optional>
#include <span>
#include <string>
#include <type_traits>
#include <vector>

#include "rtas/config.hpp"
#include "rtas/detail/hash.hpp"
#include "rtas/detail/morton.hpp"
#include "rtas/detail/prefetch.hpp"
#include "rtas/fwd.hpp"
#include "rtas/result.hpp"
#include "rtas/tlas_packer.hpp"
#include "rtas/traits.hpp"

namespace rtas {

// Dense handle of one retained instance. Trivially copyable; stale forever once its instance is removed (the
// generation moves on), which every API detects: a stale handle is errc::stale_handle, never another instance.
struct instance_handle {
    static constexpr std::uint32_t invalid_index = 0xFFFFFFFFu;
    std::uint32_t index = invalid_index;
    std::uint32_t generation = 0;

    constexpr bool valid() const noexcept { return index != invalid_index; }
    friend constexpr bool operator==(const instance_handle&, const instance_handle&) = default;
};

// The packed per-instance fields. custom_index and sbt_offset have 24 bits, mask and flags 8 (out of range:
// errc::out_of_range).
struct instance_fields {
    std::uint32_t mask = default_instance_mask;   // ANDed with the ray's cull mask
    std::uint32_t flags = default_instance_flags; // VkGeometryInstanceFlagsKHR
    std::uint32_t custom_index = 0;               // gl_InstanceCustomIndexEXT
    std::uint32_t sbt_offset = 0;                 // instanceShaderBindingTableRecordOffset

    friend constexpr bool operator==(const instance_fields&, const instance_fields&) = default;
};

// One placement: which mesh, where, with which fields.
template <class MeshKey>
struct basic_placement {
    MeshKey mesh{};                          // the mesh's key, as the BLAS cache identifies it
    transform3x4 transform = identity_transform; // row-major 3x4, object to world; must be finite
    instance_fields fields{};
};

// Axis-aligned box (object space for a mesh, world space for an instance). Empty (lo > hi) means unknown.
struct aabb {
    float lo[3] = {1, 1, 1};
    float hi[3] = {0, 0, 0};

    constexpr bool empty() const noexcept { return lo[0] > hi[0] || lo[1] > hi[1] || lo[2] > hi[2]; }
};

// A run of changed records: indices [first, first + count) of records().
struct record_range {
    std::uint32_t first = 0;
    std::uint32_t count = 0;
};

enum class build_action : std::uint8_t {
    none,    // nothing changed since the last build: record no build, the last TLAS is exact
    update,  // refit the last TLAS (VK_BUILD_ACCELERATION_STRUCTURE_MODE_UPDATE_KHR) with the same count
    rebuild, // full build (slots were compacted and reordered by this collect)
};

enum class build_reason : std::uint8_t {
    unchanged,        // none: no record changed
    changed,          // update: records changed, no rebuild rule fired
    first_build,      // no TLAS has been built from this set
    requested,        // request_rebuild() or abandon()
    count_grew,       // slots were added past the built count
    activity_changed, // hole_address 0 and a slot changed between active and inactive (VUID-...-pInfos-03663/03664)
    holes,            // dead holes exceed max_hole_fraction of the built count
    degraded,         // summed instance-box growth passes max_growth
    update_limit,     // max_updates consecutive updates since the last build
};

constexpr const char* to_string(build_reason r) noexcept {
    switch (r) {
    case build_reason::unchanged: return "unchanged";
    case build_reason::changed: return "changed";
    case build_reason::first_build: return "first build";
    case build_reason::requested: return "requested";
    case build_reason::count_grew: return "count grew";
    case build_reason::activity_changed: return "activity changed";
    case build_reason::holes: return "holes";
    case build_reason::degraded: return "degraded";
    case build_reason::update_limit: return "update limit";
    }
    return "?";
}

struct build_decision {
    build_action action = build_action::none;
    build_reason reason = build_reason::unchanged;

    friend constexpr bool operator==(const build_decision&, const build_decision&) = default;
};

// When to rebuild instead of updating. The whole rule is rtas::decide below.
struct update_policy {
    // Rebuild when dead holes (removed instances' slots) exceed this fraction of the built count. Holes cost trace
    // time (degenerate instances still sit in the tree) and the slots they hold; 0 rebuilds on any dead hole.
    double max_hole_fraction = 0.25;
    // Rebuild when the summed growth of instance boxes since the build -- per slot, the half-perimeter of (box at
    // the build joined with the box now) minus that of the box at the build -- exceeds this fraction of the summed
    // half-perimeters at the build plus that of the scene's box. 1.0: on average every box has doubled its extent,
    // so the refit's nodes overlap about as much again as the built tree's.
    double max_growth = 1.0;
    // Rebuild after this many consecutive updates; 0: no limit (the growth rule measures what the limit guesses).
    std::uint32_t max_updates = 0;
};

// What the decision reads of a set (instance_set::status()).
struct instance_set_status {
    bool built = false;              // a build has been decided since creation
    bool rebuild_requested = false;  // request_rebuild() / abandon() pending
    bool inactive_holes = false;     // hole_address is 0: holes are inactive instances
    std::uint32_t slots = 0;         // records in the array (the next TLAS's instance count unless it rebuilds)
    std::uint32_t built_slots = 0;   // records of the last build
    std::uint32_t dead_holes = 0;    // slots below built_slots with no instance
    std::uint32_t activity_flips = 0; // slots below built_slots whose active/inactive state differs from the build
    std::uint32_t updates = 0;       // consecutive updates since the last build
    std::size_t dirty = 0;           // records changed since the last collect
    double growth = 0;               // summed box growth since the build
    double built_extent = 0;         // summed half-perimeters at the build plus the scene box's
};

// The update-versus-rebuild rule: pure, so the Vulkan layer and the tests can ask it about any state.
constexpr build_decision decide(const update_policy& p, const instance_set_status& s) noexcept {
    if (!s.built) return {build_action::rebuild, build_reason::first_build};
    if (s.rebuild_requested) return {build_action::rebuild, build_reason::requested};
    if (s.slots > s.built_slots) return {build_action::rebuild, build_reason::count_grew};
    if (s.inactive_holes && s.activity_flips != 0) return {build_action::rebuild, build_reason::activity_changed};
    if (s.dirty == 0) return {build_action::none, build_reason::unchanged};
    if (double(s.dead_holes) > p.max_hole_fraction * double(s.built_slots))
        return {build_action::rebuild, build_reason::holes};
    if (s.growth > p.max_growth * s.built_extent) return {build_action::rebuild, build_reason::degraded};
    if (p.max_updates != 0 && s.updates >= p.max_updates) return {build_action::rebuild, build_reason::update_limit};
    return {build_action::update, build_reason::changed};
}

// What one collect() answers: what to upload into the persistent instance buffer and what to build from it.
struct upload_plan {
    build_decision decision{};
    std::uint32_t count = 0;              // the TLAS's instance count (= records in the buffer that matter)
    std::span<const record_range> ranges; // runs to copy, ascending and disjoint; valid until the set next changes
    std::size_t records = 0;              // records in the runs: what stage() writes
    std::uint64_t bytes = 0;              // records * 64: the upload
};

// Counters since creation.
struct instance_set_stats {
    std::uint64_t collects = 0;
    std::uint64_t skipped = 0;            // collects that answered none
    std::uint64_t updates = 0;
    std::uint64_t rebuilds = 0;
    std::uint64_t records_uploaded = 0;   // sum of upload_plan::records
    std::uint64_t bytes_uploaded = 0;
    std::uint64_t mesh_events = 0;        // on_blas_ready / on_blas_gone calls that changed something
};

struct instance_set_create_info {
    // Instances (and slots) reserved up front, so the first frames do not reallocate.
    std::uint32_t initial_capacity = 0;
    // BLAS address of hole records: the Vulkan layer's empty BLAS (see the header comment); 0: holes are inactive.
    std::uint64_t hole_address = 0;
    update_policy policy{};
};

namespace detail {
// Mesh keys the set accepts: unsigned integers (mesh_traits::key, blas_cache::pointer_key) and blas_handle.
template <class K>
concept instance_mesh_key = std::unsigned_integral<K> || std::same_as<K, blas_handle>;

template <class K>
constexpr std::uint64_t mesh_key_bits(const K& k) noexcept {
    if constexpr (std::same_as<K, blas_handle>) return std::uint64_t(k.generation) << 32 | k.index;
    else return static_cast<std::uint64_t>(k);
}
} // namespace detail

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
        free_nodes_.reserve(n);
        reserve_slots(n);
        mesh_map_.reserve(std::min<std::size_t>(n, 1u << 16));
    }

    // ---- instances --------------------------------------------------------------------------------------------
    // Adds a placement; its record is active once its mesh's BLAS is ready (on_blas_ready), a hole until then.
    // Errors, nothing added: errc::non_finite_transform, errc::out_of_range (a field too wide),
    // errc::capacity_exceeded (2^32 - 1 instances). O(1) amortised.
    result<instance_handle> add(const placement& p) {
        if (auto e = check(p.transform, p.fields, "add")) return std::move(*e);
        if (nodes_.size() == npos && free_nodes_.empty())
            return make_error(errc::capacity_exceeded, "instance_set::add: too many instances");
        // Allocate first: every container that may grow is grown before anything is committed.
        const bool new_node = free_nodes_.empty();
        if (new_node) {
            room_for_one(nodes_, nodes_.size());
            room_for_one(free_nodes_, nodes_.size()); // remove() pushes without allocating
        }
        const bool new_slot = free_slots_.empty();
        if (new_slot) reserve_slots(std::size_t(slots_) + 1);
        const std::uint64_t bits = detail::mesh_key_bits(p.mesh);
        std::uint32_t m = mesh_map_.find(bits);
        if (m == detail::flat_u64_map::npos) reserve_mesh();
        // Commit: nothing below allocates.
        if (m == detail::flat_u64_map::npos) m = new_mesh(p.mesh, bits);
        std::uint32_t n;
        if (new_node) {
            nodes_.emplace_back();
            n = static_cast<std::uint32_t>(nodes_.size() - 1);
        } else {
            n = free_nodes_.back();
            free_nodes_.pop_back();
        }
        std::uint32_t s;
        if (new_slot) {
            s = slots_++;
        } else {
            s = free_slots_.back();
            free_slots_.pop_back();
            if (s < built_slots_) --dead_holes_;
        }
        node& nd = nodes_[n];
        nd.transform = p.transform;
        nd.fields = p.fields;
        nd.mesh = m;
        nd.slot = s;
        nd.live = true;
        link(n, m);
        slot_[s].owner = n;
        write_slot(s);
        ++live_;
        return instance_handle{n, nd.generation};
    }

    // Removes an instance: its slot becomes a dead hole this frame; the handle is stale from now on. O(1).
    result<void> remove(instance_handle h) {
        if (!live(h)) return stale("remove");
        node& nd = nodes_[h.index];
        const std::uint32_t s = nd.slot;
        unlink(h.index);
        nd.live = false;
        ++nd.generation;
        free_nodes_.push_back(h.index); // capacity reserved by add
        --live_;
        slot_[s].owner = npos;
        if (s + 1 == slots_ && s >= built_slots_) {
            // The newest slot, never built: drop it (an add and remove within one frame cost nothing).
            clear_dirty(s);
            --slots_;
        } else {
            free_slots_.push_back(s); // capacity reserved by reserve_slots
            if (s < built_slots_) ++dead_holes_;
            write_slot(s);
        }
        release_mesh_if_unused(nd.mesh);
        return {};
    }

    // Moves an instance. Errors, nothing changed: errc::stale_handle, errc::non_finite_transform. O(1);
    // allocation-free. Setting the transform it already has changes nothing.
    result<void> set_transform(instance_handle h, const transform3x4& t) {
        if (!live(h)) return stale("set_transform");
        if (!finite(t)) return make_error(errc::non_finite_transform, "instance_set::set_transform: transform holds "
                                                                      "NaN or infinity");
        node& nd = nodes_[h.index];
        if (std::memcmp(&nd.transform, &t, sizeof t) == 0) return {};
        nd.transform = t;
        write_slot(nd.slot);
        return {};
    }

    // Moves many instances: as set_transform for each (handle, transform) pair in order, with the memory of later
    // pairs prefetched (a frame's movers are usually spread over the whole set, so each one would otherwise wait
    // for its node, record and slot state in turn). Validates every pair first: errc::invalid_argument (spans of
    // different sizes), errc::stale_handle, errc::non_finite_transform leave the set unchanged. O(pairs);
    // allocation-free.
    result<void> set_transforms(std::span<const instance_handle> hs, std::span<const transform3x4> ts) {
        if (hs.size() != ts.size())
            return make_error(errc::invalid_argument, "instance_set::set_transforms: " + std::to_string(hs.size()) +
                                                          " handles, " + std::to_string(ts.size()) + " transforms");
        const std::size_t k = hs.size();
        for (std::size_t i = 0; i < k; ++i) {
            if (i + prefetch_distance < k && hs[i + prefetch_distance].index < nodes_.size())
                detail::prefetch(&nodes_[hs[i + prefetch_distance].index]);
            if (!live(hs[i])) return stale("set_transforms");
            if (!finite(ts[i]))
                return make_error(errc::non_finite_transform, "instance_set::set_transforms: transform " +
                                                                  std::to_string(i) + " holds NaN or infinity");
        }
        for (std::size_t i = 0; i < k; ++i) {
            if (i + prefetch_distance < k) {
                const std::uint32_t s = nodes_[hs[i + prefetch_distance].index].slot;
                detail::prefetch(&records_[s]);
                detail::prefetch(reinterpret_cast<const unsigned char*>(&records_[s]) + sizeof(instance_record) - 1);
                detail::prefetch(&slot_[s]);
            }
            node& nd = nodes_[hs[i].index];
            if (std::memcmp(&nd.transform, &ts[i], sizeof(transform3x4)) == 0) continue;
            nd.transform = ts[i];
            write_slot(nd.slot);
        }
        return {};
    }

    // Changes an instance's mask, flags, custom index and SBT offset. Errors, nothing changed: errc::stale_handle,
    // errc::out_of_range. O(1); allocation-free.
    result<void> set_fields(instance_handle h, const instance_fields& f) {
        if (!live(h)) return stale("set_fields");
        if (auto e = check(nodes_[h.index].transform, f, "set_fields")) return std::move(*e);
        node& nd = nodes_[h.index];
        if (nd.fields == f) return {};
        nd.fields = f;
        write_slot(nd.slot);
        return {};
    }

    // The placement behind a handle (errc::stale_handle for a stale one).
    result<placement> get(instance_handle h) const {
        if (!live(h)) return stale("get");
        const node& nd = nodes_[h.index];
        return placement{meshes_[nd.mesh].key, nd.transform, nd.fields};
    }
    bool contains(instance_handle h) const noexcept { return live(h); }
    // The slot (record index) an instance occupies now; it changes only at a rebuild. npos-like 0xFFFFFFFF if stale.
    std::uint32_t slot_of(instance_handle h) const noexcept { return live(h) ? nodes_[h.index].slot : npos; }

    // ---- mesh events ------------------------------------------------------------------------------------------
    // The BLAS of `mesh` is ready at `address`: built, or its address changed (compaction, a refit's rebuild).
    // Every instance of the mesh is rewritten with it (and becomes active). local_bounds: the mesh's object-space
    // box, for the refit-quality rule (unknown: instances count as points at their translation). Errors:
    // errc::invalid_argument for address 0. O(instances of the mesh); allocates only for a mesh with no instance
    // yet (its entry remembers the address for later adds).
    result<void> on_blas_ready(const MeshKey& mesh, std::uint64_t address, const aabb& local_bounds = {}) {
        if (address == 0) return make_error(errc::invalid_argument, "instance_set::on_blas_ready: BLAS address 0");
        const std::uint64_t bits = detail::mesh_key_bits(mesh);
        std::uint32_t m = mesh_map_.find(bits);
        if (m == detail::flat_u64_map::npos) {
            reserve_mesh();
            m = new_mesh(mesh, bits);
        }
        mesh_entry& me = meshes_[m];
        if (me.ready && me.address == address && std::memcmp(&me.bounds, &local_bounds, sizeof(aabb)) == 0) return {};
        me.ready = true;
        me.address = address;
        me.bounds = local_bounds;
        rewrite_instances(m);
        ++stats_.mesh_events;
        return {};
    }
    // The BLAS of `mesh` is gone (evicted, removed, failed): its instances become holes this frame and never
    // reference the freed BLAS. An unknown mesh is not an error (nothing references it). O(instances of the mesh);
    // allocation-free.
    void on_blas_gone(const MeshKey& mesh) noexcept {
        const std::uint32_t m = mesh_map_.find(detail::mesh_key_bits(mesh));
        if (m == detail::flat_u64_map::npos) return;
        mesh_entry& me = meshes_[m];
        if (!me.ready) return;
        me.ready = false;
        me.address = 0;
        rewrite_instances(m);
        ++stats_.mesh_events;
        release_mesh_if_unused(m);
    }
    // The BLAS of `mesh` changed in place (a refit that kept its address): the records are unchanged, but the TLAS
    // must be refit over the BLAS's new bounds, so the mesh's active instances count as changed (uploaded again;
    // the next collect is at least an update). A mesh that is not ready is ignored. O(instances of the mesh);
    // allocation-free.
    void on_blas_refit(const MeshKey& mesh) noexcept {
        const std::uint32_t m = mesh_map_.find(detail::mesh_key_bits(mesh));
        if (m == detail::flat_u64_map::npos || !meshes_[m].ready || meshes_[m].instances == 0) return;
        for (std::uint32_t n = meshes_[m].first; n != npos; n = nodes_[n].next) mark_dirty(nodes_[n].slot);
        ++stats_.mesh_events;
    }
    // Whether the set holds `mesh` as ready, and the instances that use it.
    bool mesh_ready(const MeshKey& mesh) const noexcept {
        const std::uint32_t m = mesh_map_.find(detail::mesh_key_bits(mesh));
        return m != detail::flat_u64_map::npos && meshes_[m].ready;
    }
    std::uint32_t mesh_instances(const MeshKey& mesh) const noexcept {
        const std::uint32_t m = mesh_map_.find(detail::mesh_key_bits(mesh));
        return m == detail::flat_u64_map::npos ? 0 : meshes_[m].instances;
    }

    // ---- frame ------------------------------------------------------------------------------------------------
    // Closes `frame`'s changes: decides the build (rtas::decide), rebuilds the slot layout when it says rebuild
    // (dead holes compacted, Morton order), and answers the runs of records the persistent instance buffer must
    // receive: every record changed since the previous collect (all of them after a rebuild). Then stage() them
    // into this frame's staging segment. Errors, nothing changed: errc::out_of_order when frame is not after the
    // previous collect's. O(changed + slots / 4096); O(slots) when it rebuilds. Allocation-free except for a
    // rebuild past the peak.
    result<upload_plan> collect(std::uint64_t frame) {
        if (collected_any_ && frame <= last_frame_)
            return make_error(errc::out_of_order, "instance_set::collect: frame " + std::to_string(frame) +
                                                      " is not after the previous collect's frame " +
                                                      std::to_string(last_frame_));
        const build_decision d = decide(info_.policy, status());
        if (d.action == build_action::rebuild) rebuild();
        ranges_.clear();
        std::size_t records = 0;
        if (d.action != build_action::none) records = drain_dirty();
        collected_any_ = true;
        last_frame_ = frame;
        ++stats_.collects;
        switch (d.action) {
        case build_action::none: ++stats_.skipped; break;
        case build_action::update: ++stats_.updates; ++updates_; break;
        case build_action::rebuild: ++stats_.rebuilds; updates_ = 0; break;
        }
        stats_.records_uploaded += records;
        stats_.bytes_uploaded += records * instance_record_size;
        plan_ = upload_plan{d, slots_, std::span<const record_range>(ranges_.data(), ranges_.size()), records,
                            records * instance_record_size};
        return plan_;
    }

    // Writes the records of the last collect's runs, run after run, into out (the frame's staging segment; mapped
    // memory is only written, sequentially). Returns the records written; out must hold upload_plan::records
    // (asserted; fewer are written otherwise). Call before the set next changes. Allocation-free.
    std::size_t stage(std::span<instance_record> out) const noexcept {
        RTAS_ASSERT(out.size() >= plan_.records, "instance_set::stage: the span is smaller than upload_plan::records");
        std::size_t w = 0;
        for (const record_range& r : ranges_) {
            const std::size_t n = std::min<std::size_t>(r.count, out.size() - w);
            std::memcpy(out.data() + w, records_.data() + r.first, n * sizeof(instance_record));
            w += n;
            if (w == out.size()) break;
        }
        return w;
    }

    // The frame last collected will never be submitted (the engine dropped its command buffer): the persistent
    // buffer did not receive its runs and its TLAS was never built, so the next collect rebuilds and uploads every
    // record. Call it from the same place as the frame contract's abandon.
    void abandon() noexcept {
        mark_all_dirty();
        rebuild_requested_ = true;
    }
    // The next collect rebuilds (the Vulkan layer's own reason, e.g. its TLAS was lost), uploading every record.
    void request_rebuild() noexcept {
        mark_all_dirty();
        rebuild_requested_ = true;
    }
    // The persistent buffer lost its contents (reallocated without a copy): the next collect uploads every record.
    void request_full_upload() noexcept { mark_all_dirty(); }

    // Replaces the policy for later collects.
    void set_policy(const update_policy& p) noexcept { info_.policy = p; }
    // Replaces hole_address; every hole record is rewritten (O(slots)).
    void set_hole_address(std::uint64_t address) noexcept {
        info_.hole_address = address;
        for (std::uint32_t s = 0; s < slots_; ++s) write_slot(s);
    }

    // ---- observers --------------------------------------------------------------------------------------------
    // The record array, [0, slots()): what the persistent instance buffer holds once every plan has been copied.
    std::span<const instance_record> records() const noexcept { return {records_.data(), slots_}; }
    std::uint32_t slots() const noexcept { return slots_; }
    std::size_t size() const noexcept { return live_; } // live instances
    bool empty() const noexcept { return live_ == 0; }
    std::uint32_t built_slots() const noexcept { return built_slots_; }
    std::size_t dirty_records() const noexcept { return dirty_count_; }
    // What rtas::decide reads now.
    instance_set_status status() const noexcept {
        instance_set_status s;
        s.built = built_;
        s.rebuild_requested = rebuild_requested_;
        s.inactive_holes = info_.hole_address == 0;
        s.slots = slots_;
        s.built_slots = built_slots_;
        s.dead_holes = dead_holes_;
        s.activity_flips = activity_flips_;
        s.updates = updates_;
        s.dirty = dirty_count_;
        s.growth = growth_;
        s.built_extent = built_extent_;
        return s;
    }
    // The decision the next collect would take if nothing else changes.
    build_decision next_decision() const noexcept { return decide(info_.policy, status()); }
    const upload_plan& last_plan() const noexcept { return plan_; }
    const instance_set_stats& stats() const noexcept { return stats_; }
    const instance_set_create_info& info() const noexcept { return info_; }

private:
    static constexpr std::uint32_t npos = 0xFFFFFFFFu;
    // Pairs ahead that set_transforms prefetches.
    static constexpr std::size_t prefetch_distance = 16;

    struct node {
        transform3x4 transform = identity_transform;
        instance_fields fields{};
        std::uint32_t mesh = npos;
        std::uint32_t slot = npos;
        std::uint32_t prev = npos; // the mesh's instance list
        std::uint32_t next = npos;
        std::uint32_t generation = 0;
        bool live = false;
    };
    struct mesh_entry {
        MeshKey key{};
        std::uint64_t bits = 0;
        std::uint64_t address = 0;
        aabb bounds{};
        std::uint32_t first = npos; // first instance (node index)
        std::uint32_t instances = 0;
        bool ready = false;
        bool used = false;          // the entry is in mesh_map_
    };
    // Per slot, in one place (a change touches one cache line of it): its owner, and for built slots the state
    // the decision compares with (activity and box at the build, the box's growth now).
    struct slot_state {
        std::uint32_t owner = npos; // node index; npos for a dead hole
        float growth = 0;           // box_growth of the slot's record against `built`
        aabb built{};
        bool built_active = false;  // its record was active (address != 0) at the build
    };

    bool live(instance_handle h) const noexcept {
        return h.index < nodes_.size() && nodes_[h.index].live && nodes_[h.index].generation == h.generation;
    }
    static error stale(const char* what) {
        return make_error(errc::stale_handle, std::string("instance_set::") + what + ": stale instance handle");
    }

    static bool finite(const transform3x4& t) noexcept {
        std::uint32_t bits[12];
        std::memcpy(bits, &t, sizeof bits);
        std::uint32_t bad = 0;
        for (std::uint32_t b : bits) bad |= static_cast<std::uint32_t>((b & 0x7f800000u) == 0x7f800000u);
        return bad == 0;
    }
    static std::optional<error> check(const transform3x4& t, const instance_fields& f, const char* what) {
        if (!finite(t))
            return make_error(errc::non_finite_transform, std::string("instance_set::") + what +
                                                              ": transform holds NaN or infinity");
        if (f.custom_index > max_instance_custom_index || f.sbt_offset > max_instance_sbt_offset ||
            f.mask > max_instance_mask || f.flags > max_instance_flags)
            return make_error(errc::out_of_range, std::string("instance_set::") + what + ": custom index " +
                                                      std::to_string(f.custom_index) + ", SBT offset " +
                                                      std::to_string(f.sbt_offset) + ", mask " + std::to_string(f.mask) +
                                                      ", flags " + std::to_string(f.flags) +
                                                      " (custom index and SBT offset have 24 bits, mask and flags 8)");
        return std::nullopt;
    }

    // Grows every per-slot array to hold n slots (allocate first: the set is unchanged on bad_alloc).
    void reserve_slots(std::size_t n) {
        if (n <= records_.size()) return;
        std::size_t cap = std::max<std::size_t>(records_.size() * 2, 64);
        while (cap < n) cap *= 2;
        const std::size_t words = (cap + 63) / 64, words1 = (words + 63) / 64;
        std::vector<instance_record> rec(records_);
        rec.resize(cap);
        std::vector<slot_state> st(slot_);
        st.resize(cap);
        std::vector<std::uint64_t> d0(dirty0_), d1(dirty1_);
        d0.resize(words, 0);
        d1.resize(words1, 0);
        free_slots_.reserve(cap);
        records_.swap(rec);
        slot_.swap(st);
        dirty0_.swap(d0);
        dirty1_.swap(d1);
    }

    // Room for `size + 1` elements, growing geometrically (a reserve of exactly size + 1 would copy per add).
    template <class V>
    static void room_for_one(V& v, std::size_t size) {
        if (v.capacity() > size) return;
        v.reserve(std::max<std::size_t>(2 * v.capacity(), std::max<std::size_t>(size + 1, 16)));
    }
    // Room for one more mesh entry, and for its index in free_meshes_ once released.
    void reserve_mesh() {
        room_for_one(meshes_, meshes_.size());
        room_for_one(free_meshes_, meshes_.size());
        mesh_map_.reserve(mesh_map_.size() + 1);
    }

    std::uint32_t new_mesh(const MeshKey& key, std::uint64_t bits) {
        std::uint32_t m;
        if (!free_meshes_.empty()) {
            m = free_meshes_.back();
            free_meshes_.pop_back();
        } else {
            meshes_.emplace_back();
            m = static_cast<std::uint32_t>(meshes_.size() - 1);
        }
        meshes_[m] = mesh_entry{};
        meshes_[m].key = key;
        meshes_[m].bits = bits;
        meshes_[m].used = true;
        mesh_map_.insert_or_assign(bits, m);
        return m;
    }
    // A mesh entry with no instance and no ready BLAS carries nothing: forget it.
    void release_mesh_if_unused(std::uint32_t m) noexcept {
        mesh_entry& me = meshes_[m];
        if (!me.used || me.instances != 0 || me.ready) return;
        mesh_map_.erase(me.bits);
        me.used = false;
        free_meshes_.push_back(m); // capacity reserved with the entry
    }

    void link(std::uint32_t n, std::uint32_t m) noexcept {
        mesh_entry& me = meshes_[m];
        node& nd = nodes_[n];
        nd.prev = npos;
        nd.next = me.first;
        if (me.first != npos) nodes_[me.first].prev = n;
        me.first = n;
        ++me.instances;
    }
    void unlink(std::uint32_t n) noexcept {
        node& nd = nodes_[n];
        mesh_entry& me = meshes_[nd.mesh];
        if (nd.prev != npos) nodes_[nd.prev].next = nd.next;
        else me.first = nd.next;
        if (nd.next != npos) nodes_[nd.next].prev = nd.prev;
        nd.prev = nd.next = npos;
        --me.instances;
    }
    void rewrite_instances(std::uint32_t m) noexcept {
        for (std::uint32_t n = meshes_[m].first; n != npos; n = nodes_[n].next) write_slot(nodes_[n].slot);
    }

    // ---- records ----------------------------------------------------------------------------------------------
    // The four bit-fields as one 8-byte store, as the packer writes them (first declared in the low bits; the
    // packer's static_assert pins the layout). Values were range-checked at add / set_fields.
    static void put_fields(instance_record& r, std::uint64_t custom, std::uint64_t mask, std::uint64_t sbt,
                           std::uint64_t flags) noexcept {
        const std::uint64_t word = custom | mask << instance_custom_index_bits |
                                   (sbt | flags << instance_sbt_offset_bits) << 32;
        std::memcpy(reinterpret_cast<unsigned char*>(&r) + offsetof(instance_record, blas_address) - sizeof word, &word,
                    sizeof word);
    }
    // Whether slot s holds a hole (no instance, or its mesh has no ready BLAS).
    bool is_hole(std::uint32_t s) const noexcept {
        const std::uint32_t n = slot_[s].owner;
        return n == npos || !meshes_[nodes_[n].mesh].ready;
    }
    // What slot s must hold now.
    instance_record make_record(std::uint32_t s) const noexcept {
        instance_record r{};
        const std::uint32_t n = slot_[s].owner;
        if (!is_hole(s)) {
            const node& nd = nodes_[n];
            r.transform = nd.transform;
            put_fields(r, nd.fields.custom_index, nd.fields.mask, nd.fields.sbt_offset, nd.fields.flags);
            r.blas_address = meshes_[nd.mesh].address;
        } else {
            // A hole: a point at the translation (a removed one keeps its last), invisible to every ray.
            const transform3x4& t = n != npos ? nodes_[n].transform : records_[s].transform;
            r.transform = transform3x4{{{0, 0, 0, t.m[0][3]}, {0, 0, 0, t.m[1][3]}, {0, 0, 0, t.m[2][3]}}};
            put_fields(r, 0, 0, 0, 0);
            r.blas_address = info_.hole_address;
        }
        return r;
    }
    // Rewrites slot s from its owner; marks it dirty if its bytes changed; keeps the decision's counters.
    void write_slot(std::uint32_t s) noexcept {
        const instance_record r = make_record(s);
        instance_record& cur = records_[s];
        if (std::memcmp(&cur, &r, sizeof r) == 0) return;
        if (s < built_slots_) {
            slot_state& q = slot_[s];
            const bool was = (cur.blas_address != 0) != q.built_active;
            const bool now = (r.blas_address != 0) != q.built_active;
            activity_flips_ = activity_flips_ - std::uint32_t(was) + std::uint32_t(now);
            growth_ -= double(q.growth);
            q.growth = is_hole(s) ? 0.0f : static_cast<float>(box_growth(q.built, world_box(s, r)));
            growth_ += double(q.growth);
        }
        cur = r;
        mark_dirty(s);
    }

    // ---- boxes (refit quality) --------------------------------------------------------------------------------
    static double half_perimeter(const aabb& b) noexcept {
        if (b.empty()) return 0;
        return double(b.hi[0] - b.lo[0]) + double(b.hi[1] - b.lo[1]) + double(b.hi[2] - b.lo[2]);
    }
    static aabb join(const aabb& a, const aabb& b) noexcept {
        if (a.empty()) return b;
        if (b.empty()) return a;
        aabb r;
        for (int i = 0; i < 3; ++i) {
            r.lo[i] = std::min(a.lo[i], b.lo[i]);
            r.hi[i] = std::max(a.hi[i], b.hi[i]);
        }
        return r;
    }
    static double box_growth(const aabb& built, const aabb& now) noexcept {
        return half_perimeter(join(built, now)) - half_perimeter(built);
    }
    // World box of record r in slot s: its mesh's local box transformed (unknown bounds: the translation point).
    aabb world_box(std::uint32_t s, const instance_record& r) const noexcept {
        const float tx = r.transform.m[0][3], ty = r.transform.m[1][3], tz = r.transform.m[2][3];
        aabb w{{tx, ty, tz}, {tx, ty, tz}};
        if (is_hole(s)) return w;
        const aabb& lb = meshes_[nodes_[slot_[s].owner].mesh].bounds;
        if (lb.empty()) return w;
        // Arvo's method: each output axis gathers the min / max of every matrix term.
        for (int i = 0; i < 3; ++i) {
            for (int j = 0; j < 3; ++j) {
                const float a = r.transform.m[i][j] * lb.lo[j], b = r.transform.m[i][j] * lb.hi[j];
                w.lo[i] += std::min(a, b);
                w.hi[i] += std::max(a, b);
            }
        }
        return w;
    }

    // ---- dirty bitmap -----------------------------------------------------------------------------------------
    void mark_dirty(std::uint32_t s) noexcept {
        const std::uint64_t bit = std::uint64_t(1) << (s & 63);
        std::uint64_t& w = dirty0_[s >> 6];
        if (w & bit) return;
        w |= bit;
        dirty1_[s >> 12] |= std::uint64_t(1) << ((s >> 6) & 63);
        ++dirty_count_;
    }
    void clear_dirty(std::uint32_t s) noexcept {
        const std::uint64_t bit = std::uint64_t(1) << (s & 63);
        std::uint64_t& w = dirty0_[s >> 6];
        if (!(w & bit)) return;
        w &= ~bit;
        --dirty_count_; // the level-1 bit may stay set over an empty word: the scan skips it
    }
    void mark_all_dirty() noexcept {
        for (std::uint32_t s = 0; s < slots_; ++s) mark_dirty(s);
    }
    // Appends the dirty slots below slots_ as coalesced runs to ranges_ (in index order) and clears the bitmap.
    // Returns the records in the runs.
    std::size_t drain_dirty() noexcept {
        std::size_t records = 0;
        std::uint32_t run_first = 0, run_end = 0; // current run [run_first, run_end); empty when equal
        const std::size_t words1 = (std::size_t(slots_) + 4095) / 4096;
        for (std::size_t i1 = 0; i1 < dirty1_.size(); ++i1) {
            std::uint64_t b1 = dirty1_[i1];
            if (b1 == 0) continue;
            dirty1_[i1] = 0;
            if (i1 >= words1) { // bits of slots dropped since they were marked: clear them
                for (; b1; b1 &= b1 - 1) dirty0_[i1 * 64 + std::size_t(std::countr_zero(b1))] = 0;
                continue;
            }
            for (; b1; b1 &= b1 - 1) {
                const std::size_t i0 = i1 * 64 + std::size_t(std::countr_zero(b1));
                std::uint64_t b0 = dirty0_[i0];
                dirty0_[i0] = 0;
                for (; b0; b0 &= b0 - 1) {
                    const auto s = static_cast<std::uint32_t>(i0 * 64 + std::size_t(std::countr_zero(b0)));
                    if (s >= slots_) continue;
                    if (s == run_end && run_end != run_first) {
                        ++run_end;
                    } else {
                        if (run_end != run_first) ranges_.push_back({run_first, run_end - run_first});
                        run_first = s;
                        run_end = s + 1;
                    }
                    ++records;
                }
            }
        }
        if (run_end != run_first) ranges_.push_back({run_first, run_end - run_first});
        dirty_count_ = 0;
        return records;
    }

    // ---- rebuild ----------------------------------------------------------------------------------------------
    // Compacts dead slots away, orders the live instances along a Morton curve of their translations, rewrites
    // every record and marks all dirty; the build-time state (boxes, activity, counts) starts again.
    void rebuild() {
        // Live slots and their translations.
        keys_.clear();
        order_.clear();
        float lo[3] = {0, 0, 0}, hi[3] = {0, 0, 0};
        bool first = true;
        for (std::uint32_t s = 0; s < slots_; ++s) {
            const std::uint32_t n = slot_[s].owner;
            if (n == npos) continue;
            const transform3x4& t = nodes_[n].transform;
            for (int a = 0; a < 3; ++a) {
                const float v = t.m[a][3];
                lo[a] = first || v < lo[a] ? v : lo[a];
                hi[a] = first || v > hi[a] ? v : hi[a];
            }
            first = false;
            order_.push_back(s);
        }
        constexpr double cells = double((1u << detail::morton_bits_per_axis) - 1);
        double scale[3];
        for (int a = 0; a < 3; ++a) scale[a] = hi[a] > lo[a] ? cells / (double(hi[a]) - double(lo[a])) : 0.0;
        keys_.resize(order_.size());
        for (std::size_t i = 0; i < order_.size(); ++i) {
            const transform3x4& t = nodes_[slot_[order_[i]].owner].transform;
            std::uint32_t q[3];
            for (int a = 0; a < 3; ++a) q[a] = static_cast<std::uint32_t>((double(t.m[a][3]) - double(lo[a])) * scale[a]);
            keys_[i] = detail::morton3_lut(q[0], q[1], q[2]);
        }
        detail::radix_sort_pairs(keys_, order_, tmp_keys_, tmp_order_);

        // New layout: slot i is the i-th live instance along the curve.
        const auto live_slots = static_cast<std::uint32_t>(order_.size());
        for (std::uint32_t i = 0; i < live_slots; ++i) tmp_owner_.push_back(slot_[order_[i]].owner);
        for (std::uint32_t s = 0; s < slots_; ++s) slot_[s].owner = npos;
        for (std::uint32_t i = 0; i < live_slots; ++i) {
            slot_[i].owner = tmp_owner_[i];
            nodes_[tmp_owner_[i]].slot = i;
        }
        tmp_owner_.clear();
        // Dirty bits of dropped slots are cleared by the drain (they lie at or past the new slots_).
        for (std::uint32_t s = live_slots; s < slots_; ++s) clear_dirty(s);
        slots_ = live_slots;
        free_slots_.clear();
        built_slots_ = 0; // write_slot below must not touch the quality state
        for (std::uint32_t s = 0; s < slots_; ++s) {
            records_[s] = make_record(s);
            mark_dirty(s);
        }
        // Build-time state.
        built_ = true;
        rebuild_requested_ = false;
        built_slots_ = slots_;
        dead_holes_ = 0;
        activity_flips_ = 0;
        growth_ = 0;
        aabb scene{};
        double sum = 0;
        for (std::uint32_t s = 0; s < slots_; ++s) {
            const instance_record& r = records_[s];
            slot_state& q = slot_[s];
            q.built_active = r.blas_address != 0;
            q.built = world_box(s, r);
            q.growth = 0;
            sum += half_perimeter(q.built);
            scene = join(scene, q.built);
        }
        built_extent_ = sum + half_perimeter(scene);
    }

    instance_set_create_info info_;
    std::vector<node> nodes_;                 // by handle index
    std::vector<std::uint32_t> free_nodes_;
    std::vector<mesh_entry> meshes_;
    std::vector<std::uint32_t> free_meshes_;
    detail::flat_u64_map mesh_map_;           // mesh key bits -> meshes_ index
    std::vector<instance_record> records_;    // [0, slots_) in use; its size is the slot capacity
    std::vector<slot_state> slot_;            // per slot; its size is the slot capacity
    std::vector<std::uint32_t> free_slots_;   // dead slots a new instance may take
    std::vector<std::uint64_t> dirty0_;       // bit per slot
    std::vector<std::uint64_t> dirty1_;       // bit per dirty0_ word that may be non-zero
    std::size_t dirty_count_ = 0;
    std::vector<record_range> ranges_;        // the last collect's runs
    std::vector<std::uint64_t> keys_, tmp_keys_;          // rebuild scratch
    std::vector<std::uint32_t> order_, tmp_order_, tmp_owner_;
    upload_plan plan_{};
    instance_set_stats stats_{};
    std::uint32_t slots_ = 0;
    std::uint32_t built_slots_ = 0;
    std::uint32_t dead_holes_ = 0;
    std::uint32_t activity_flips_ = 0;
    std::uint32_t updates_ = 0;
    std::size_t live_ = 0;
    double growth_ = 0;
    double built_extent_ = 0;
    std::uint64_t last_frame_ = 0;
    bool collected_any_ = false;
    bool built_ = false;
    bool rebuild_requested_ = false;
};

// The common case: meshes named by their 64-bit key.
using instance_set = basic_instance_set<>;
using placement = basic_placement<std::uint64_t>;

} // namespace rtas

#endif // RTAS_INSTANCE_SET_HPP
