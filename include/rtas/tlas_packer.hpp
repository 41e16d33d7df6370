#ifndef RTAS_TLAS_PACKER_HPP
#define RTAS_TLAS_PACKER_HPP

// Draw context -> 64-byte TLAS instance records, written into caller memory (typically a persistently mapped,
// host-visible instance buffer of the current frame in flight). Makes no Vulkan calls.
//
// Per render object (through draw_access): validate the fields, look the mesh up (lookup(mesh) -> blas_ref; the
// backend plugs its cache in, and the lookup itself queues missing meshes: a mesh that is not ready is skipped and
// asked for), then emit a record. Render objects that name the same BLAS with the same transform and fields (an
// engine drawing one object per surface) become ONE record, adjacent or not. Optionally the records are ordered
// along a Morton curve of their translations (builders that keep input order trace such a TLAS much faster); each
// record keeps its own custom index, so shaders still find their object.
//
// Memory and passes (see docs/PERFORMANCE.md for measurements):
//  - both off: records are written straight into the span, one sequential pass. With GCC or Clang on x86 this
//    pass is compiled twice, for SSE2 and for AVX2 (function target attributes; the consumer's flags are not
//    touched), and the AVX2 one runs where the CPU has AVX2 (asked once per process). Same records and stats.
//    Into a 64-byte aligned span (a mapped buffer's start is: minMemoryMapAlignment >= 64) on x86, each record,
//    one whole cache line there, is written with non-temporal stores unless non_temporal_stores is off.
//  - coalescing: still one pass. A record equal to the previous candidate is dropped at once (per-surface
//    objects are adjacent); the others are batched (coalesce_batch at a time), hashed, their table
//    slots prefetched, then probed in an open-addressing table of (hash tag, index) pairs. New records are kept in
//    a packer-owned host copy (the exact compare on a tag match reads that copy, never the span) and written to the
//    span in the same pass, in first-occurrence order.
//  - Morton order: records (deduplicated first when coalescing) and their translations are staged in host memory,
//    the codes radix-sorted, and the span written in one sequential gather pass.
// Mapped write-combined memory is only ever written, sequentially, and never past its end. All scratch is reused:
// no allocation once the peak object count is reached. No virtual calls; the lookup and traits are inlined.
// Not thread-safe: one packer per packing thread.

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <iterator>
#include <limits>
#include <memory>
#include <ranges>
#include <span>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/detail/coalesce_table.hpp"
#include "rtas/detail/hash.hpp"
#include "rtas/detail/prefetch.hpp"
#include "rtas/detail/spatial_order.hpp"
#include "rtas/detail/transform_rows.hpp"
#include "rtas/fwd.hpp"
#include "rtas/instance_record.hpp"
#include "rtas/result.hpp"
#include "rtas/traits.hpp"

// Marks the packer's rare paths (rejection messages, table growth) out of line and cold.
#if defined(__GNUC__) || defined(__clang__)
#  define RTAS_PACKER_COLD [[gnu::cold, gnu::noinline]]
#  define RTAS_PACKER_INLINE [[gnu::always_inline]] inline
#else
#  define RTAS_PACKER_COLD
#  define RTAS_PACKER_INLINE inline
#endif

namespace rtas {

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
    // Order-dependent key of the written records: which BLAS sits at which position, and which staged object it
    // came from. Equal keys and counts from one frame to the next mean the same structures in the same slots --
    // the condition under which a TLAS update (refit) keeps its quality. A Morton reorder changes the key.
    std::uint64_t order_key = 0;
};

struct tlas_packer_create_info {
    // Merge objects with identical (BLAS, transform, mask, flags, custom index, SBT offset) into one record.
    bool coalesce = true;
    // Order records along a 63-bit Morton curve of their translations (stable for equal codes).
    bool spatial_order = false;
    // Objects the scratch is sized for up front.
    std::size_t initial_capacity = 0;
    // Both modes off, a span whose start is 64-byte aligned, x86: write the records with non-temporal stores.
    // Each record is then one whole cache line, sent to memory without first being read into the cache (a plain
    // store to cacheable memory reads the line in before it overwrites it), and the pass ends with an sfence.
    // Right for a buffer the GPU reads; turn it off when the CPU reads the span soon after packing (it would
    // find it in memory, not in the cache). Records, stats and rejections are the same either way.
    bool non_temporal_stores = true;
};

// basic_tlas_packer<Allocator>: reusable scratch for packing; Allocator allocates the staged instance_records.
template <class Allocator = std::allocator<instance_record>>
class basic_tlas_packer {
public:
    explicit basic_tlas_packer(const tlas_packer_create_info& info = {}, const Allocator& alloc = Allocator{})
        : info_(info), stage_(alloc) {
        reserve(info.initial_capacity);
    }

    const tlas_packer_create_info& create_info() const noexcept { return info_; }
    void set_coalesce(bool on) noexcept { info_.coalesce = on; }
    void set_spatial_order(bool on) noexcept { info_.spatial_order = on; }
    void set_non_temporal_stores(bool on) noexcept { info_.non_temporal_stores = on; }
    void reserve(std::size_t objects) {
        if (stage_.size() < objects) stage_.resize(objects);
        if (info_.spatial_order) spatial_.reserve(objects);
        table_.reserve(objects);
        if (objects > table_hint_) table_hint_ = objects;
    }

    // Packs dc into out. lookup(mesh) is called once per valid object with what draw_traits::mesh returns (const
    // Mesh&, const Mesh* or std::shared_ptr<Mesh>) and returns something convertible to blas_ref. Returns the stats,
    // or errc::capacity_exceeded when the unique records exceed out.size() (then the first out.size() records are
    // written, stats() says how many were required, and nothing is written past the span).
    template <class DrawContext, class Lookup>
    result<pack_stats> pack(const DrawContext& dc, std::span<instance_record> out, Lookup&& lookup) {
        if constexpr (!draw_context_type<DrawContext>) {
            // One readable error naming the part that failed (draw_access's static_asserts), nothing after it.
            (void)sizeof(draw_access<DrawContext>);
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
    // Records hashed and prefetched together when coalescing (enough to cover the table's memory latency).
    static constexpr std::size_t coalesce_batch = 32;
    // Records ahead that the Morton gather prefetches.
    static constexpr std::size_t gather_prefetch_distance = 16;
    // The cache line (bytes) the plain pass's non-temporal stores fill whole, one record each.
    static constexpr std::uintptr_t record_line = 64;
    static_assert(sizeof(instance_record) == record_line, "instance_record: one record must fill one cache line");
    // Runs of equal Morton codes up to this length are deduplicated by pairwise compares, longer ones by hashing.
    static constexpr std::size_t small_run = 16;

    template <class DrawContext, class Lookup>
    result<pack_stats> pack_impl(const DrawContext& dc, std::span<instance_record> out, Lookup& lookup) {
        using D = draw_access<DrawContext>;
        stats_ = pack_stats{};
        has_rejection_ = false;
        rejection_ = error{};
        const bool coalesce = info_.coalesce, order = info_.spatial_order;
        instance_record r;

        if (!coalesce && !order) {
            const bool whole_lines = (reinterpret_cast<std::uintptr_t>(out.data()) & (record_line - 1)) == 0;
            if (info_.non_temporal_stores && whole_lines) pack_plain_on<true, D>(dc, out, lookup);
            else pack_plain_on<false, D>(dc, out, lookup);
        } else if (!order) {
            // Coalescing, first-occurrence order, written to the span as it goes.
            staged_ = 0;
            table_.begin(table_hint_);
            std::size_t batched = 0;
            bool have_prev = false;
            for (const auto& obj : D::objects(dc)) {
                if (!make_record<D>(obj, lookup, r)) continue;
                // Fast path: equal to the previous candidate (per-surface objects come back to back).
                if (have_prev && same(batch_[batched ? batched - 1 : coalesce_batch - 1], r)) {
                    ++stats_.coalesced;
                    continue;
                }
                have_prev = true;
                // Hash now and prefetch the home slot, so the probe at the flush finds it in cache.
                batch_hash_[batched] = detail::coalesce_table::hash(r);
                table_.prefetch_home(batch_hash_[batched]);
                batch_[batched++] = r;
                if (batched == coalesce_batch) {
                    flush_batch(batched, out);
                    batched = 0;
                }
            }
            if (batched) flush_batch(batched, out);
            table_hint_ = staged_;
        } else {
            // Morton order: stage (dropping adjacent duplicates when coalescing), sort, then drop the other
            // duplicates, which share their Morton code and so sit in the same run of equal codes.
            staged_ = 0;
            for (const auto& obj : D::objects(dc)) {
                if (!make_record<D>(obj, lookup, r)) continue;
                if (coalesce && staged_ && same(stage_[staged_ - 1], r)) {
                    ++stats_.coalesced;
                    continue;
                }
                stage_ordered(r);
            }
            std::size_t n = staged_;
            spatial_.sort(n);
            if (coalesce && n > 1) n = drop_sorted_duplicates();
            const std::size_t w = n < out.size() ? n : out.size();
            gather(out.first(w));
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

    // The plain pass on the AVX2 rows where the CPU has them, else on the default rows.
    template <bool Stream, class D, class DrawContext, class Lookup>
    RTAS_PACKER_INLINE void pack_plain_on(const DrawContext& dc, std::span<instance_record> out, Lookup& lookup) {
#if defined(RTAS_DETAIL_ROWS_AVX2)
        if (detail::avx2_rows_supported()) pack_plain_avx2<Stream, D>(dc, out, lookup);
        else pack_plain<detail::default_rows, Stream, D>(dc, out, lookup);
#else
        pack_plain<detail::default_rows, Stream, D>(dc, out, lookup);
#endif
    }

    // Both modes off: each record goes from registers straight to its slot of the span, the counters and the
    // order key stay in locals (a store to the span could alias the packer's members), the order key's terms
    // advance by addition. Same checks, lookups, records, stats and rejections as make_record. Rows is the row
    // policy (detail::default_rows, or detail::avx2_rows from pack_plain_avx2); Stream: Rows::stream (the span
    // 64-byte aligned) instead of Rows::store.
    template <class Rows, bool Stream, class D, class DrawContext, class Lookup>
    RTAS_PACKER_INLINE void pack_plain(const DrawContext& dc, std::span<instance_record> out, Lookup& lookup) {
        instance_record* const first = out.data();
        instance_record* const end = first + out.size();
        instance_record* next = first; // the next record's slot
        std::size_t overflow = 0;
        // slot_key's two terms for the next slot's position, advanced by addition; the factors are held in
        // registers across the loop instead of re-created as 64-bit immediates in every iteration.
        std::uint64_t key = 0, source_term = slot_source_seed, position_term = slot_position_seed;
        const std::uint64_t source_factor = detail::opaque(slot_source_factor),
                            position_factor = detail::opaque(slot_position_factor);
        decltype(auto) objects = D::objects(dc);
        const auto begin = std::ranges::begin(objects);
        const auto last = std::ranges::end(objects);
        // A random-access range with a sized end gives an object's index from its iterator (computed on a
        // rejection only) and the count from its end; other ranges count in the loop.
        using iterator = std::remove_const_t<decltype(begin)>;
        using sentinel = std::remove_const_t<decltype(last)>;
        constexpr bool indexed =
            std::ranges::random_access_range<decltype(objects)> && std::sized_sentinel_for<sentinel, iterator>;
        std::size_t counted = 0;
        for (auto it = begin; it != last; ++it) {
            const auto& obj = *it;
            // The object's index, for a rejection message only.
            const auto index = [&, n = counted] {
                if constexpr (indexed) return static_cast<std::size_t>(it - begin);
                else return n;
            };
            if constexpr (!indexed) ++counted;
            typename Rows::type t;
            std::uint64_t fields;
            // A not-ready object is counted at the end: not rejected, written or overflowing.
            const std::uint64_t address = object_step<Rows, D>(obj, lookup, index, [] {}, t, fields);
            if (address == 0) continue;
            if (next == end) [[unlikely]] {
                ++overflow;
                continue;
            }
            if constexpr (Stream) Rows::stream(next++, t, fields, address);
            else Rows::store(next++, t, fields, address);
            key += slot_key_of_terms(address, source_term, position_term);
            source_term += source_factor;
            position_term += position_factor;
        }
        if constexpr (Stream) Rows::stream_fence();
        if constexpr (indexed) stats_.visited = static_cast<std::size_t>(last - begin);
        else stats_.visited = counted;
        stats_.written = static_cast<std::size_t>(next - first);
        stats_.overflow = overflow;
        stats_.skipped_not_ready = stats_.visited - stats_.written - overflow - stats_.rejected;
        stats_.order_key = key;
    }

#if defined(RTAS_DETAIL_ROWS_AVX2)
    // The plain pass compiled for AVX2 (the loop, the lookup and the traits inlined into it); only where
    // detail::avx2_rows_supported().
    template <bool Stream, class D, class DrawContext, class Lookup>
    RTAS_DETAIL_TARGET_AVX2 void pack_plain_avx2(const DrawContext& dc, std::span<instance_record> out,
                                                 Lookup& lookup) {
        pack_plain<detail::avx2_rows, Stream, D>(dc, out, lookup);
    }
#endif

    // One object's steps, the same in every mode: its rows (into t, through the row policy Rows) and fields word
    // (into fields), the combined finiteness and range check, the lookup (only for an object that passed), and
    // the check of a ready answer's address. Returns the BLAS address, or 0 when the object yields no record:
    // rejected (counted, the message names index(), the object's position) or not ready (not_ready() called).
    template <class Rows, class D, class Object, class Lookup, class Index, class NotReady>
    RTAS_PACKER_INLINE std::uint64_t object_step(const Object& obj, Lookup& lookup, const Index& index,
                                                 NotReady&& not_ready, typename Rows::type& t, std::uint64_t& fields) {
        t = Rows::load(D::traits::transform(obj));
        const std::uint64_t mask = D::mask(obj), flags = D::flags(obj), custom = D::custom_index(obj),
                            sbt = D::sbt_offset(obj);
        fields = detail::fields_word(custom, mask, sbt, flags);
        const bool finite = Rows::finite(t);
        if (!(finite & detail::fields_in_range(custom, mask, sbt, flags))) [[unlikely]] {
            reject_invalid(index(), finite, custom, sbt, mask, flags);
            return 0;
        }
        const blas_ref ref = static_cast<blas_ref>(lookup(D::mesh_of(obj)));
        if (!ref.ready) {
            not_ready();
            return 0;
        }
        if (ref.address == 0) [[unlikely]] reject_null_address(index());
        return ref.address;
    }

    // Validates obj, looks its mesh up and fills r (object_step on the default rows); false (counted in the
    // stats) when obj yields no record.
    template <class D, class Object, class Lookup>
    RTAS_PACKER_INLINE bool make_record(const Object& obj, Lookup& lookup, instance_record& r) {
        const std::size_t index = stats_.visited++;
        detail::transform_rows t;
        std::uint64_t fields;
        const std::uint64_t address = object_step<detail::default_rows, D>(
            obj, lookup, [index] { return index; }, [this] { ++stats_.skipped_not_ready; }, t, fields);
        if (address == 0) return false;
        store_record(r, t, fields, address);
        return true;
    }

    // Writes one whole record: the rows, then the four bit-fields and the address as one 16-byte store (a later
    // 16-byte copy of it forwards from one store but stalls on two, or on partial-word bit-field writes).
    // Bit-field order on the ABIs Vulkan supports: first declared in the low bits (instance_record.hpp pins it).
    RTAS_PACKER_INLINE static void store_record(instance_record& dst, const detail::transform_rows& t,
                                                std::uint64_t fields, std::uint64_t address) noexcept {
        check_record_layout();
        detail::default_rows::store(&dst, t, fields, address);
    }
    // The row policies' store writes the transform at byte 0 and (fields, address) at byte 48.
    static constexpr void check_record_layout() noexcept {
        static_assert(offsetof(instance_record, blas_address) + sizeof(std::uint64_t) == sizeof(instance_record),
                      "instance_record: the address must be its last 8 bytes (VkAccelerationStructureInstanceKHR layout)");
        static_assert(offsetof(instance_record, transform) == 0 && sizeof(transform3x4) == 48 &&
                          sizeof(transform3x4) + 2 * sizeof(std::uint64_t) == sizeof(instance_record),
                      "instance_record: the transform must be its first 48 bytes (VkAccelerationStructureInstanceKHR layout)");
    }

    // The rejection paths build messages; kept out of line so the per-object path stays small and inlined.
    // Object `index` failed the combined check: a non-finite transform is reported before an out-of-range field.
    RTAS_PACKER_COLD void reject_invalid(std::size_t index, bool finite, std::uint64_t custom, std::uint64_t sbt,
                                         std::uint64_t mask, std::uint64_t flags) {
        if (!finite)
            reject(errc::non_finite_transform,
                   "render object " + std::to_string(index) + ": transform holds NaN or infinity");
        else
            reject(errc::out_of_range, "render object " + std::to_string(index) + ": custom index " +
                                           std::to_string(custom) + ", SBT offset " + std::to_string(sbt) + ", mask " +
                                           std::to_string(mask) + ", flags " + std::to_string(flags) +
                                           " (custom index and SBT offset have 24 bits, mask and flags 8)");
    }
    RTAS_PACKER_COLD void reject_null_address(std::size_t index) {
        reject(errc::invalid_argument,
               "render object " + std::to_string(index) + ": lookup answered ready with BLAS address 0");
    }

    void reject(errc code, std::string message) {
        ++stats_.rejected;
        if (!has_rejection_) {
            has_rejection_ = true;
            rejection_ = make_error(code, std::move(message));
        }
    }

    static bool same(const instance_record& a, const instance_record& b) noexcept {
        return detail::coalesce_table::same(a, b);
    }

    // Stages r and its translation (Morton order), keeping the translation bounds.
    RTAS_PACKER_INLINE void stage_ordered(const instance_record& r) {
        if (staged_ == stage_.size() || staged_ == spatial_.capacity()) grow_stage();
        spatial_.put(staged_, r.transform);
        stage_[staged_++] = r;
    }

    // Staging grows by doubling (only past the peak); its size is the capacity, staged_ the count.
    RTAS_PACKER_COLD void grow_stage() {
        const std::size_t cap = staged_ < 16 ? 32 : staged_ * 2;
        if (stage_.size() < cap) stage_.resize(cap);
        if (info_.spatial_order) spatial_.grow(cap);
    }

    // Deduplicates batch_[0, count) (hashed, home slots prefetched as they were batched) in order. New records
    // are staged and written to the span while it has room.
    void flush_batch(std::size_t count, std::span<instance_record> out) {
        const std::uint64_t* h = batch_hash_;
        for (std::size_t i = 0; i < count; ++i) {
            const instance_record& r = batch_[i];
            if (table_.full_for(staged_)) grow_table();
            if (!table_.insert_unique(stage_, r, h[i], static_cast<std::uint32_t>(staged_))) {
                ++stats_.coalesced;
                continue;
            }
            if (staged_ == stage_.size()) grow_stage();
            stage_[staged_++] = r;
            if (stats_.written < out.size()) {
                stats_.order_key += slot_key(r.blas_address, stats_.written, stats_.written);
                out[stats_.written++] = r;
            } else {
                ++stats_.overflow;
            }
        }
    }

    // Doubles the coalescing table, re-entering the staged records (rare: the table starts at last frame's size).
    RTAS_PACKER_COLD void grow_table() { table_.grow(stage_, staged_); }

    // After spatial_.sort: drops from its order every record equal to an earlier one. Equal records have equal
    // codes, so only runs of equal codes are compared; within a run the sort kept staging (= input) order, so the
    // first occurrence survives, as when deduplicating before the sort. Returns the unique count (the order's size).
    std::size_t drop_sorted_duplicates() {
        const std::size_t n = spatial_.keys().size();
        std::uint32_t* ord = spatial_.order().data();
        const std::uint64_t* key = spatial_.keys().data();
        std::size_t u = 0;
        for (std::size_t i = 0; i < n;) {
            std::size_t j = i + 1;
            while (j < n && key[j] == key[i]) ++j;
            if (j - i == 1) {
                ord[u++] = ord[i];
            } else if (j - i <= small_run) {
                const std::size_t first = u;
                for (std::size_t k = i; k < j; ++k) {
                    const std::uint32_t s = ord[k];
                    bool dup = false;
                    for (std::size_t m = first; m < u && !dup; ++m) dup = same(stage_[ord[m]], stage_[s]);
                    if (dup) ++stats_.coalesced;
                    else ord[u++] = s;
                }
            } else {
                // Many records in one cell (e.g. everything at one position): hash them.
                table_.begin(j - i);
                for (std::size_t k = i; k < j; ++k) {
                    const std::uint32_t s = ord[k];
                    if (table_.insert_unique(stage_, stage_[s], detail::coalesce_table::hash(stage_[s]), s)) ord[u++] = s;
                    else ++stats_.coalesced;
                }
            }
            i = j;
        }
        spatial_.order().resize(u);
        return u;
    }

    // out[i] = stage_[order[i]], sequential writes, random reads prefetched ahead.
    void gather(std::span<instance_record> out) {
        const std::size_t w = out.size();
        const instance_record* src = stage_.data();
        const std::uint32_t* ord = spatial_.order().data();
        const std::size_t ahead = w > gather_prefetch_distance ? w - gather_prefetch_distance : 0;
        std::size_t i = 0;
        std::uint64_t key = 0;
        for (; i < ahead; ++i) {
            detail::prefetch(&src[ord[i + gather_prefetch_distance]]);
            out[i] = src[ord[i]];
            key += slot_key(src[ord[i]].blas_address, ord[i], i);
        }
        for (; i < w; ++i) {
            out[i] = src[ord[i]];
            key += slot_key(src[ord[i]].blas_address, ord[i], i);
        }
        stats_.order_key = key;
    }

    // One term of pack_stats::order_key: BLAS `address` from staged object `source` at position `position`. A
    // multiply-fold of the address (keyed by the source) with the position: a different BLAS at one position,
    // or two BLAS swapped, changes the sum but for a 64-bit collision.
    static std::uint64_t slot_key(std::uint64_t address, std::size_t source, std::size_t position) noexcept {
        return slot_key_of_terms(address, slot_source_seed + std::uint64_t(source) * slot_source_factor,
                                 slot_position_seed + std::uint64_t(position) * slot_position_factor);
    }
    // The same with the two affine terms given (mod 2^64), which a sequential pass advances by addition.
    static constexpr std::uint64_t slot_source_seed = 0xa0761d6478bd642full;
    static constexpr std::uint64_t slot_source_factor = 0x9e3779b97f4a7c15ull;
    static constexpr std::uint64_t slot_position_seed = 0xe7037ed1a0b428dbull;
    static constexpr std::uint64_t slot_position_factor = 0xc2b2ae3d27d4eb4full;
    static std::uint64_t slot_key_of_terms(std::uint64_t address, std::uint64_t source_term,
                                           std::uint64_t position_term) noexcept {
        return detail::fold64(address ^ source_term, position_term);
    }

    using record_alloc = typename std::allocator_traits<Allocator>::template rebind_alloc<instance_record>;

    tlas_packer_create_info info_;
    std::vector<instance_record, record_alloc> stage_;        // staged records [0, staged_), input order
    std::size_t staged_ = 0;
    detail::coalesce_table table_;                            // finds records staged before (coalescing)
    std::size_t table_hint_ = 0;                              // unique records expected (last frame's count)
    instance_record batch_[coalesce_batch]{};                 // coalescing candidates awaiting their probe
    std::uint64_t batch_hash_[coalesce_batch]{};              // and their hashes
    detail::spatial_order spatial_;                           // staged translations and their order (Morton)
    pack_stats stats_{};
    error rejection_{};
    bool has_rejection_ = false;
};

using tlas_packer = basic_tlas_packer<>;

} // namespace rtas

#undef RTAS_PACKER_COLD
#undef RTAS_PACKER_INLINE

#endif // RTAS_TLAS_PACKER_HPP
