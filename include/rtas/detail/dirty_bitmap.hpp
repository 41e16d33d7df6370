#ifndef RTAS_DETAIL_DIRTY_BITMAP_HPP
#define RTAS_DETAIL_DIRTY_BITMAP_HPP

// Internal: the retained instance set's changed-slot tracking. A two-level bitmap, a bit per slot and a bit per
// 64-slot word that may be non-zero, with a count of the set bits: mark and clear are O(1), a static frame costs a
// counter test, and drain() answers the marked slots as ascending coalesced runs without a sort, in
// O(marked + slots / 4096). Capacity grows only through grown(), which copies (allocate first, then swap).

#include <bit>
#include <cstddef>
#include <cstdint>
#include <vector>

namespace rtas::detail {

class dirty_bitmap {
public:
    // A copy with room for `slots` slots (the new bits clear); throws only std::bad_alloc, leaving *this as it was.
    dirty_bitmap grown(std::size_t slots) const {
        const std::size_t words = (slots + 63) / 64, words1 = (words + 63) / 64;
        dirty_bitmap d(*this);
        if (d.level0_.size() < words) d.level0_.resize(words, 0);
        if (d.level1_.size() < words1) d.level1_.resize(words1, 0);
        return d;
    }

    void mark(std::uint32_t s) noexcept {
        const std::uint64_t bit = std::uint64_t(1) << (s & 63);
        std::uint64_t& w = level0_[s >> 6];
        if (w & bit) return;
        w |= bit;
        level1_[s >> 12] |= std::uint64_t(1) << ((s >> 6) & 63);
        ++count_;
    }
    // Marks the slots 64 * i + j for each set bit j of `bits` (one word of a pass in slot order).
    void mark_word(std::size_t i, std::uint64_t bits) noexcept {
        if (bits == 0) return;
        std::uint64_t& w = level0_[i];
        count_ += std::size_t(std::popcount(bits & ~w));
        w |= bits;
        level1_[i >> 6] |= std::uint64_t(1) << (i & 63);
    }
    void clear(std::uint32_t s) noexcept {
        const std::uint64_t bit = std::uint64_t(1) << (s & 63);
        std::uint64_t& w = level0_[s >> 6];
        if (!(w & bit)) return;
        w &= ~bit;
        --count_; // the level-1 bit may stay set over an empty word: the drain skips it
    }
    void mark_all(std::uint32_t slots) noexcept {
        for (std::uint32_t s = 0; s < slots; ++s) mark(s);
    }
    // Marked slots.
    std::size_t count() const noexcept { return count_; }

    // Calls emit(first, count) for each run of marked slots below `slots`, in ascending order, coalesced, and
    // clears every bit (those at or past `slots` too, without emitting them). Returns the slots in the runs.
    template <class Emit>
    std::size_t drain(std::uint32_t slots, Emit&& emit) noexcept {
        std::size_t marked = 0;
        std::uint32_t run_first = 0, run_end = 0; // current run [run_first, run_end); empty when equal
        const std::size_t words1 = (std::size_t(slots) + 4095) / 4096;
        for (std::size_t i1 = 0; i1 < level1_.size(); ++i1) {
            std::uint64_t b1 = level1_[i1];
            if (b1 == 0) continue;
            level1_[i1] = 0;
            if (i1 >= words1) { // bits of slots dropped since they were marked: clear them
                for (; b1; b1 &= b1 - 1) level0_[i1 * 64 + std::size_t(std::countr_zero(b1))] = 0;
                continue;
            }
            for (; b1; b1 &= b1 - 1) {
                const std::size_t i0 = i1 * 64 + std::size_t(std::countr_zero(b1));
                std::uint64_t b0 = level0_[i0];
                level0_[i0] = 0;
                const auto word_first = static_cast<std::uint32_t>(i0 * 64);
                if (b0 == ~std::uint64_t(0) && std::size_t(word_first) + 64 <= slots) { // a whole word: one step
                    if (word_first == run_end && run_end != run_first) {
                        run_end += 64;
                    } else {
                        if (run_end != run_first) emit(run_first, run_end - run_first);
                        run_first = word_first;
                        run_end = word_first + 64;
                    }
                    marked += 64;
                    continue;
                }
                for (; b0; b0 &= b0 - 1) {
                    const auto s = static_cast<std::uint32_t>(i0 * 64 + std::size_t(std::countr_zero(b0)));
                    if (s >= slots) continue;
                    if (s == run_end && run_end != run_first) {
                        ++run_end;
                    } else {
                        if (run_end != run_first) emit(run_first, run_end - run_first);
                        run_first = s;
                        run_end = s + 1;
                    }
                    ++marked;
                }
            }
        }
        if (run_end != run_first) emit(run_first, run_end - run_first);
        count_ = 0;
        return marked;
    }

private:
    std::vector<std::uint64_t> level0_; // bit per slot
    std::vector<std::uint64_t> level1_; // bit per level0_ word that may be non-zero
    std::size_t count_ = 0;
};

} // namespace rtas::detail

#endif // RTAS_DETAIL_DIRTY_BITMAP_HPP
