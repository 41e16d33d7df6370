#ifndef RTAS_BLAS_TABLE_HPP
#define RTAS_BLAS_TABLE_HPP

// The device BLAS table's CPU mirror: one 16-byte entry per BLAS-cache slot, indexed by blas_handle.index, which an
// engine's shader reads (shaders/rtas/instances.glsl) to turn a handle into a BLAS address without trusting it: the
// entry carries the slot's current generation, so a handle of a freed slot never resolves, and a state, so a BLAS
// still building or given up on never does either. Makes no Vulkan calls.
//
// Who writes it: the BLAS cache (rtas/blas_entry_table.hpp, enable_blas_table()) sets a slot's entry at each of its
// transitions: request -> pending; built, compacted or rebuilt into new storage -> ready with the new address;
// unbuilt (an abandoned frame) -> pending; given up -> failed; removed, evicted or its owner expired -> free with
// the bumped generation. O(1) per event, never a walk over the cache.
//
// How it reaches the device: one persistent device-local table (rtas/vulkan/device_instances.hpp). Each frame
// collect() answers the entries changed since the previous collect as ascending, coalesced index runs, stage()
// writes them into the frame's host-visible staging segment, and the Vulkan layer copies each run to its place
// (vkCmdCopyBuffer) in the frame's command buffer, before the frame's shaders read the table. One table serves every
// frame in flight: frame N's copies are ordered after frame N-1's reads by a barrier on the one queue, and frame N's
// shaders see exactly the cache as it was when frame N recorded (a frame in flight never needs its own copy; the
// same reasoning as the retained TLAS's one instance buffer, docs/ARCHITECTURE.md). A new device buffer (growth)
// gets every entry: request_full_upload(). A frame whose command buffer is dropped after collect() calls abandon():
// its runs are collected again. O(changed + capacity / 4096) per collect; steady frames allocate nothing. Not
// thread-safe: one owner thread (the cache's).

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "rtas/config.hpp"
#include "rtas/detail/dirty_bitmap.hpp"

namespace rtas {

// One entry: the std430 layout the shader reads (shaders/rtas/instances.glsl's rtas_blas_entry: uvec2 address,
// uint generation, uint state), little-endian, 16 bytes, 8-aligned.
struct blas_table_entry {
    std::uint64_t address = 0;    // the BLAS's device address when ready, else 0
    std::uint32_t generation = 0; // the slot's current generation: a handle is live exactly when its generation is this
    std::uint32_t state = 0;      // blas_table_ready | _pending | _failed; 0: a free slot

    friend constexpr bool operator==(const blas_table_entry&, const blas_table_entry&) = default;
};
static_assert(sizeof(blas_table_entry) == 16 && alignof(blas_table_entry) == 8,
              "rtas::blas_table_entry must match the shader's 16-byte rtas_blas_entry (uvec2, uint, uint)");
static_assert(offsetof(blas_table_entry, address) == 0 && offsetof(blas_table_entry, generation) == 8 &&
                  offsetof(blas_table_entry, state) == 12,
              "rtas::blas_table_entry's offsets must match rtas_blas_entry in shaders/rtas/instances.glsl");

// State bits (exactly one is set in a live slot's entry).
inline constexpr std::uint32_t blas_table_ready = 1u;   // built or compacted: the address may be instanced this frame
inline constexpr std::uint32_t blas_table_pending = 2u; // queued or building: will become ready (the shader requests it)
inline constexpr std::uint32_t blas_table_failed = 4u;  // the build was given up on (removed and requested again to retry)

// A run of changed entries: [first, first + count).
struct blas_table_range {
    std::uint32_t first = 0;
    std::uint32_t count = 0;
    friend constexpr bool operator==(const blas_table_range&, const blas_table_range&) = default;
};

// What one collect() answers: the runs to copy (ascending, disjoint, coalesced; valid until the next collect or
// abandon) and the entries in them (stage() writes that many).
struct blas_table_upload {
    std::span<const blas_table_range> ranges;
    std::uint32_t entries = 0;
    bool full = false; // every entry [0, capacity()) goes up (request_full_upload)
};

class blas_table {
public:
    // Room for `initial_capacity` entries (all free: address 0, generation 0, state 0).
    explicit blas_table(std::uint32_t initial_capacity = 0) { reserve(initial_capacity); }

    // Entries the device table must hold: every index set so far is below it. Grows geometrically (x2) by reserve().
    std::uint32_t capacity() const noexcept { return static_cast<std::uint32_t>(entries_.size()); }
    // Entry i (i < capacity()).
    const blas_table_entry& operator[](std::uint32_t i) const noexcept {
        RTAS_ASSERT(i < entries_.size(), "rtas::blas_table: index past capacity");
        return entries_[i];
    }
    std::span<const blas_table_entry> entries() const noexcept { return entries_; }

    // Makes capacity() at least `entries` (doubling; new entries free). Allocate first: a std::bad_alloc leaves the
    // table as it was. The device buffer must grow with it (the Vulkan layer compares capacities each frame).
    void reserve(std::uint32_t entries) {
        if (entries <= entries_.size()) return;
        std::size_t want = std::max<std::size_t>(entries_.size(), 64);
        while (want < entries) want *= 2;
        detail::dirty_bitmap d = dirty_.grown(want);
        std::vector<blas_table_entry> e;
        e.reserve(want);
        ranges_.reserve(want / 2 + 1); // collect() never allocates: at most one run per two entries, plus one
        e = entries_;
        e.resize(want);
        entries_ = std::move(e);
        dirty_ = std::move(d);
    }

    // Sets entry `index` (< capacity(): reserve first), marking it changed when it differs. O(1), allocation-free.
    void set(std::uint32_t index, const blas_table_entry& e) noexcept {
        RTAS_ASSERT(index < entries_.size(), "rtas::blas_table::set: index past capacity (reserve first)");
        if (entries_[index] == e) return;
        entries_[index] = e;
        dirty_.mark(index);
    }

    // Every entry goes up with the next collect (the device table is a new buffer).
    void request_full_upload() noexcept { full_ = true; }
    // Entries changed since the previous collect (a full upload counts as capacity()).
    std::size_t changed() const noexcept { return full_ ? entries_.size() : dirty_.count(); }

    // The entries changed since the previous collect as ascending coalesced runs, and clears the changes.
    // O(changed + capacity / 4096); allocation-free.
    blas_table_upload collect() noexcept {
        ranges_.clear();
        std::uint32_t n = 0;
        last_full_ = full_;
        if (full_) {
            (void)dirty_.drain(capacity(), [](std::uint32_t, std::uint32_t) {});
            if (capacity() != 0) ranges_.push_back({0, capacity()});
            n = capacity();
            full_ = false;
        } else {
            n = static_cast<std::uint32_t>(dirty_.drain(capacity(), [this](std::uint32_t first, std::uint32_t count) {
                ranges_.push_back({first, count});
            }));
        }
        collected_ = n;
        return {ranges_, n, last_full_};
    }

    // Writes the entries of the last collect's runs, run after run, into `out` (out.size() >= its `entries`).
    // Returns the entries written.
    std::size_t stage(std::span<blas_table_entry> out) const noexcept {
        RTAS_ASSERT(out.size() >= collected_, "rtas::blas_table::stage: staging segment too small");
        std::size_t k = 0;
        for (const blas_table_range& r : ranges_) {
            std::copy_n(entries_.begin() + r.first, r.count, out.begin() + static_cast<std::ptrdiff_t>(k));
            k += r.count;
        }
        return k;
    }

    // The last collect's runs never reached the device (the frame's command buffer was dropped): they are marked
    // changed again, so the next collect answers them (with whatever changed since). O(entries in them).
    void abandon() noexcept {
        if (last_full_) full_ = true;
        for (const blas_table_range& r : ranges_)
            for (std::uint32_t i = r.first; i < r.first + r.count; ++i) dirty_.mark(i);
        ranges_.clear();
        collected_ = 0;
        last_full_ = false;
    }

private:
    std::vector<blas_table_entry> entries_;
    detail::dirty_bitmap dirty_;
    std::vector<blas_table_range> ranges_; // the last collect's runs
    std::uint32_t collected_ = 0;
    bool full_ = false;
    bool last_full_ = false;
};

} // namespace rtas

#endif // RTAS_BLAS_TABLE_HPP
