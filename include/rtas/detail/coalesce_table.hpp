#ifndef RTAS_DETAIL_COALESCE_TABLE_HPP
#define RTAS_DETAIL_COALESCE_TABLE_HPP

// Internal: the TLAS packer's coalescing table, which finds a record equal to one staged before. Open addressing
// with linear probing over (hash tag, staged index + 1) slots, at most half full; the records themselves stay in
// the caller's staging array, read only for the exact compare on a tag match. begin() activates and clears a table
// for an expected count (allocating only past the peak); grow() doubles it, re-entering what was staged.

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <vector>

#include "rtas/detail/hash.hpp"
#include "rtas/detail/prefetch.hpp"
#include "rtas/instance_record.hpp"

namespace rtas::detail {

class coalesce_table {
public:
    static std::uint64_t hash(const instance_record& r) noexcept {
        std::uint64_t w[8];
        std::memcpy(w, &r, sizeof w);
        return hash_words8(w);
    }
    static bool same(const instance_record& a, const instance_record& b) noexcept {
        return std::memcmp(&a, &b, sizeof a) == 0;
    }

    // Storage for `records` unique records, without activating it.
    void reserve(std::size_t records) {
        const std::size_t cap = capacity_for(records);
        if (slots_.size() < cap) slots_.assign(cap, slot{});
    }
    // Activates (allocating only past the peak) and clears a table for `records` unique records.
    void begin(std::size_t records) {
        cap_ = capacity_for(records);
        if (slots_.size() < cap_) slots_.resize(cap_);
        std::fill_n(slots_.begin(), cap_, slot{}); // sequential clear
    }
    // Whether one more entry than `entered` would fill the table past half (then grow first).
    bool full_for(std::size_t entered) const noexcept { return (entered + 1) * 2 > cap_; }
    // Asks for the home slot of hash h, which an insert_unique will soon probe.
    void prefetch_home(std::uint64_t h) const noexcept { prefetch(&slots_[h & (cap_ - 1)]); }

    // True if no record equal to r (hash h) is in the table; then r is entered as stage[index].
    template <class Stage>
    bool insert_unique(const Stage& stage, const instance_record& r, std::uint64_t h, std::uint32_t index) {
        const std::uint32_t tag = static_cast<std::uint32_t>(h >> 32);
        const std::size_t mask = cap_ - 1;
        for (std::size_t i = h & mask;; i = (i + 1) & mask) {
            slot& sl = slots_[i];
            if (sl.index_plus_one == 0) {
                sl = slot{index + 1, tag};
                return true;
            }
            if (sl.tag == tag && same(stage[sl.index_plus_one - 1], r)) return false;
        }
    }

    // Doubles the active table (allocating only past the peak) and re-enters stage[0, staged).
    template <class Stage>
    void grow(const Stage& stage, std::size_t staged) {
        begin(cap_);
        const std::size_t mask = cap_ - 1;
        for (std::size_t k = 0; k < staged; ++k) {
            const std::uint64_t h = hash(stage[k]);
            std::size_t i = h & mask;
            while (slots_[i].index_plus_one != 0) i = (i + 1) & mask;
            slots_[i] = slot{static_cast<std::uint32_t>(k + 1), static_cast<std::uint32_t>(h >> 32)};
        }
    }

private:
    // 0 = empty, else staged index + 1; tag = high hash bits (cheap pre-compare).
    struct slot {
        std::uint32_t index_plus_one = 0;
        std::uint32_t tag = 0;
    };
    // Slots for `records` unique records at most 50% full.
    static std::size_t capacity_for(std::size_t records) noexcept {
        std::size_t cap = flat_u64_map::min_capacity;
        while (cap < records * 2) cap *= 2;
        return cap;
    }

    std::vector<slot> slots_; // the first cap_ are in use
    std::size_t cap_ = 0;
};

} // namespace rtas::detail

#endif // RTAS_DETAIL_COALESCE_TABLE_HPP
