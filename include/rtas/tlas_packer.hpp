#ifndef RTAS_TLAS_PACKER_HPP
#define RTAS_TLAS_PACKER_HPP

// Draw context -> 64-byte TLAS instance records, written into caller memory (typically a persistently mapped,
// host-visible instance buffer of the current frame in flight). Makes no Vulkan calls.
//
// Per render object (through draw_access): validate the fields, look the mesh up (lookup(mesh) -> blas_ref; the
// backend plugs its cache in, and the lookup itself queues missing meshes: the seed's "skip not ready and ask"
// contract), then emit a record. Render objects that name the same BLAS with the same transform and fields -- the
// seed emits one per surface -- become ONE record (seed defect 8), adjacent or not. Optionally the records are
// ordered along a Morton curve of their translations (lavapipe traces unordered instances 600-1000x slower); each
// record keeps its own custom index, so shaders still find their object.
//
// Memory: with coalescing or ordering on, records are staged in host memory owned by the packer and then written
// to the span in one sequential pass (mapped write-combined memory is never read back); with both off they are
// written straight into the span. All scratch is reused: no allocation once the peak object count is reached.
// No virtual calls; the lookup and traits are inlined. Not thread-safe: one packer per packing thread.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <span>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/detail/hash.hpp"
#include "rtas/detail/morton.hpp"
#include "rtas/fwd.hpp"
#include "rtas/result.hpp"
#include "rtas/traits.hpp"

namespace rtas {

// Bit widths of the packed instance fields (Vulkan and D3D12 alike).
inline constexpr std::uint32_t instance_custom_index_bits = 24;
inline constexpr std::uint32_t instance_mask_bits = 8;
inline constexpr std::uint32_t instance_sbt_offset_bits = 24;
inline constexpr std::uint32_t instance_flags_bits = 8;
inline constexpr std::uint64_t max_instance_custom_index = (1u << instance_custom_index_bits) - 1;
inline constexpr std::uint64_t max_instance_mask = (1u << instance_mask_bits) - 1;
inline constexpr std::uint64_t max_instance_sbt_offset = (1u << instance_sbt_offset_bits) - 1;
inline constexpr std::uint64_t max_instance_flags = (1u << instance_flags_bits) - 1;

// One TLAS instance, bit-for-bit VkAccelerationStructureInstanceKHR (and D3D12_RAYTRACING_INSTANCE_DESC).
struct instance_record {
    transform3x4 transform;                                       // row-major 3x4, object to world
    std::uint32_t custom_index : instance_custom_index_bits;      // gl_InstanceCustomIndexEXT
    std::uint32_t mask : instance_mask_bits;                      // ANDed with the ray's cull mask
    std::uint32_t sbt_offset : instance_sbt_offset_bits;          // instanceShaderBindingTableRecordOffset
    std::uint32_t flags : instance_flags_bits;                    // VkGeometryInstanceFlagsKHR
    std::uint64_t blas_address;                                   // accelerationStructureReference
};
static_assert(sizeof(instance_record) == instance_record_size);
static_assert(sizeof(instance_record) == sizeof(VkAccelerationStructureInstanceKHR));
static_assert(alignof(instance_record) == alignof(VkAccelerationStructureInstanceKHR));
static_assert(offsetof(instance_record, transform) == offsetof(VkAccelerationStructureInstanceKHR, transform));
static_assert(offsetof(instance_record, blas_address) ==
              offsetof(VkAccelerationStructureInstanceKHR, accelerationStructureReference));
static_assert(std::is_trivially_copyable_v<instance_record> && std::is_standard_layout_v<instance_record>);

// Outcome of one pack. Every visited object lands in exactly one of written-or-coalesced, skipped_not_ready,
// rejected; overflow counts unique records that did not fit the span (part of `required`).
struct pack_stats {
    std::size_t visited = 0;           // render objects iterated
    std::size_t written = 0;           // records written to the span (<= span size)
    std::size_t required = 0;          // unique records this frame: a span of this size would hold them all
    std::size_t coalesced = 0;         // objects merged into an earlier identical record
    std::size_t skipped_not_ready = 0; // BLAS not ready (the lookup queued it)
    std::size_t rejected = 0;          // non-finite transform or a field out of range; see first_rejection()
    std::size_t overflow = 0;          // unique records that did not fit: required - written
};

struct tlas_packer_create_info {
    // Merge objects with identical (BLAS, transform, mask, flags, custom index, SBT offset) into one record.
    bool coalesce = true;
    // Order records along a 63-bit Morton curve of their translations (stable for equal codes).
    bool spatial_order = false;
    // Objects the scratch is sized for up front.
    std::size_t initial_capacity = 0;
};

// basic_tlas_packer<Allocator>: reusable scratch for packing; Allocator allocates the staged instance_records.
template <class Allocator>
class basic_tlas_packer {
public:
    explicit basic_tlas_packer(const tlas_packer_create_info& info = {}, const Allocator& alloc = Allocator{})
        : info_(info), stage_(alloc) {
        reserve(info.initial_capacity);
    }

    const tlas_packer_create_info& info() const noexcept { return info_; }
    void set_coalesce(bool on) noexcept { info_.coalesce = on; }
    void set_spatial_order(bool on) noexcept { info_.spatial_order = on; }
    void reserve(std::size_t objects) {
        stage_.reserve(objects);
        std::size_t cap = detail::flat_u64_map::min_capacity;
        while (cap < objects * 2) cap *= 2;
        if (slots_.size() < cap) slots_.assign(cap, slot{});
        if (objects > last_unique_) last_unique_ = objects;
    }

    // Packs dc into out. lookup(mesh) is called once per valid object with what draw_traits::mesh returns (const
    // Mesh&, const Mesh* or std::shared_ptr<Mesh>) and returns something convertible to blas_ref. Returns the stats,
    // or errc::capacity_exceeded when the unique records exceed out.size() (then the first out.size() records are
    // written, stats() says how many were required, and nothing is written past the span).
    template <class DrawContext, class Lookup>
    result<pack_stats> pack(const DrawContext& dc, std::span<instance_record> out, Lookup&& lookup) {
        static_assert(draw_context_type<DrawContext>,
                      "rtas::draw_context_type<DrawContext> not satisfied: specialise rtas::draw_traits<DrawContext> "
                      "(objects, mesh, transform) or give it an `objects` range whose elements have `mesh` and "
                      "`transform`");
        if constexpr (!draw_context_type<DrawContext>) {
            return make_error(errc::invalid_argument, "not a draw context type"); // unreachable
        } else {
            return pack_impl(dc, out, lookup);
        }
    }

    // Stats of the last pack (also after a capacity_exceeded error).
    const pack_stats& stats() const noexcept { return stats_; }
    // The first rejection of the last pack (code ok if none).
    const error& first_rejection() const noexcept { return rejection_; }

private:
    template <class DrawContext, class Lookup>
    result<pack_stats> pack_impl(const DrawContext& dc, std::span<instance_record> out, Lookup& lookup) {
        using D = draw_access<DrawContext>;
        stats_ = pack_stats{};
        has_rejection_ = false;
        rejection_ = error{};
        const bool staged = info_.coalesce || info_.spatial_order;
        stage_.clear();
        if (info_.coalesce) begin_coalesce();

        for (const auto& obj : D::objects(dc)) {
            ++stats_.visited;
            instance_record r;
            r.transform = D::transform(obj);
            const std::uint64_t mask = D::mask(obj), flags = D::flags(obj), custom = D::custom_index(obj),
                                sbt = D::sbt_offset(obj);
            if (!finite(r.transform)) {
                reject(errc::non_finite_transform, "render object " + std::to_string(stats_.visited - 1) +
                                                       ": transform holds NaN or infinity");
                continue;
            }
            if (custom > max_instance_custom_index || sbt > max_instance_sbt_offset || mask > max_instance_mask ||
                flags > max_instance_flags) {
                reject(errc::out_of_range, "render object " + std::to_string(stats_.visited - 1) + ": custom index " +
                                               std::to_string(custom) + ", SBT offset " + std::to_string(sbt) +
                                               ", mask " + std::to_string(mask) + ", flags " + std::to_string(flags) +
                                               " (custom index and SBT offset have 24 bits, mask and flags 8)");
                continue;
            }
            const blas_ref ref = static_cast<blas_ref>(lookup(D::mesh_of(obj)));
            if (!ref.ready) {
                ++stats_.skipped_not_ready;
                continue;
            }
            if (ref.address == 0) {
                reject(errc::invalid_argument, "render object " + std::to_string(stats_.visited - 1) +
                                                   ": lookup answered ready with BLAS address 0");
                continue;
            }
            r.custom_index = static_cast<std::uint32_t>(custom & max_instance_custom_index);
            r.mask = static_cast<std::uint32_t>(mask & max_instance_mask);
            r.sbt_offset = static_cast<std::uint32_t>(sbt & max_instance_sbt_offset);
            r.flags = static_cast<std::uint32_t>(flags & max_instance_flags);
            r.blas_address = ref.address;
            if (!staged) {
                if (stats_.written < out.size()) out[stats_.written++] = r;
                else ++stats_.overflow;
                continue;
            }
            if (info_.coalesce && !insert_unique(r)) {
                ++stats_.coalesced;
                continue;
            }
            stage_.push_back(r);
        }

        if (staged) {
            const std::size_t n = stage_.size();
            if (n > last_unique_) last_unique_ = n;
            const std::size_t w = n < out.size() ? n : out.size();
            if (info_.spatial_order && n > 1) {
                sort_spatially();
                for (std::size_t i = 0; i < w; ++i) out[i] = stage_[order_[i]];
            } else {
                if (w) std::memcpy(out.data(), stage_.data(), w * sizeof(instance_record));
            }
            stats_.written = w;
            stats_.overflow = n - w;
        }
        stats_.required = stats_.written + stats_.overflow;
        if (stats_.overflow)
            return make_error(errc::capacity_exceeded, "pack: " + std::to_string(stats_.required) +
                                                           " instance records required, the span holds " +
                                                           std::to_string(out.size()));
        return stats_;
    }

    // Coalescing table slot: 0 = empty, else staged index + 1; tag = high hash bits (cheap pre-compare).
    struct slot {
        std::uint32_t index_plus_one = 0;
        std::uint32_t tag = 0;
    };

    static bool finite(const transform3x4& t) noexcept {
        for (const auto& row : t.m)
            for (float v : row)
                if (!std::isfinite(v)) return false;
        return true;
    }

    void reject(errc code, std::string message) {
        ++stats_.rejected;
        if (!has_rejection_) {
            has_rejection_ = true;
            rejection_ = make_error(code, std::move(message));
        }
    }

    static std::uint64_t hash_record(const instance_record& r) noexcept {
        std::uint64_t w[8];
        std::memcpy(w, &r, sizeof w);
        std::uint64_t h = 0x9e3779b97f4a7c15ull;
        for (std::uint64_t v : w) h = detail::mix64(h ^ v) + 0x9e3779b97f4a7c15ull;
        return h;
    }

    void begin_coalesce() {
        std::size_t cap = detail::flat_u64_map::min_capacity;
        while (cap < last_unique_ * 2) cap *= 2;
        if (slots_.size() < cap) slots_.resize(cap);
        std::fill(slots_.begin(), slots_.end(), slot{}); // sequential clear, about 1 ms per 1M slots
    }

    // True if r is new (the caller stages it at index stage_.size()).
    bool insert_unique(const instance_record& r) {
        // Fast path: the seed emits one render object per surface back to back.
        if (!stage_.empty() && std::memcmp(&stage_.back(), &r, sizeof r) == 0) return false;
        if ((stage_.size() + 1) * 2 > slots_.size()) rehash();
        const std::uint64_t h = hash_record(r);
        const std::uint32_t tag = static_cast<std::uint32_t>(h >> 32);
        const std::size_t mask = slots_.size() - 1;
        for (std::size_t i = h & mask;; i = (i + 1) & mask) {
            slot& sl = slots_[i];
            if (sl.index_plus_one == 0) {
                sl = slot{static_cast<std::uint32_t>(stage_.size() + 1), tag};
                return true;
            }
            if (sl.tag == tag && std::memcmp(&stage_[sl.index_plus_one - 1], &r, sizeof r) == 0) return false;
        }
    }

    void rehash() {
        slots_.assign(slots_.size() * 2, slot{});
        const std::size_t mask = slots_.size() - 1;
        for (std::size_t k = 0; k < stage_.size(); ++k) {
            const std::uint64_t h = hash_record(stage_[k]);
            std::size_t i = h & mask;
            while (slots_[i].index_plus_one != 0) i = (i + 1) & mask;
            slots_[i] = slot{static_cast<std::uint32_t>(k + 1), static_cast<std::uint32_t>(h >> 32)};
        }
    }

    void sort_spatially() {
        const std::size_t n = stage_.size();
        float lo[3], hi[3];
        for (int a = 0; a < 3; ++a) lo[a] = hi[a] = stage_[0].transform.m[a][3];
        for (const instance_record& r : stage_)
            for (int a = 0; a < 3; ++a) {
                const float v = r.transform.m[a][3];
                lo[a] = v < lo[a] ? v : lo[a];
                hi[a] = v > hi[a] ? v : hi[a];
            }
        constexpr double cells = double((1u << detail::morton_bits_per_axis) - 1);
        double scale[3];
        for (int a = 0; a < 3; ++a) {
            const double extent = double(hi[a]) - double(lo[a]);
            scale[a] = extent > 0 ? cells / extent : 0.0;
        }
        keys_.resize(n);
        order_.resize(n);
        for (std::size_t i = 0; i < n; ++i) {
            std::uint32_t q[3];
            for (int a = 0; a < 3; ++a)
                q[a] = static_cast<std::uint32_t>((double(stage_[i].transform.m[a][3]) - double(lo[a])) * scale[a]);
            keys_[i] = detail::morton3(q[0], q[1], q[2]);
            order_[i] = static_cast<std::uint32_t>(i);
        }
        detail::radix_sort_pairs(keys_, order_, tmp_keys_, tmp_order_);
    }

    using record_alloc = typename std::allocator_traits<Allocator>::template rebind_alloc<instance_record>;

    tlas_packer_create_info info_;
    std::vector<instance_record, record_alloc> stage_;
    std::vector<slot> slots_;
    std::size_t last_unique_ = 0; // sizes the coalescing table
    std::vector<std::uint64_t> keys_, tmp_keys_;
    std::vector<std::uint32_t> order_, tmp_order_;
    pack_stats stats_{};
    error rejection_{};
    bool has_rejection_ = false;
};

} // namespace rtas

#endif // RTAS_TLAS_PACKER_HPP
