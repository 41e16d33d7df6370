#ifndef RTAS_DETAIL_HASH_HPP
#define RTAS_DETAIL_HASH_HPP

// Internal: integer mixing and a flat open-addressing map uint64 -> uint32. Not part of the public API.

#include <cstddef>
#include <cstdint>
#include <vector>

#include "rtas/config.hpp"

namespace rtas::detail {

// splitmix64 finaliser: a full-avalanche 64-bit mix. Pure function, thread-safe.
constexpr std::uint64_t mix64(std::uint64_t x) noexcept {
    x ^= x >> 30;
    x *= 0xbf58476d1ce4e5b9ull;
    x ^= x >> 27;
    x *= 0x94d049bb133111ebull;
    x ^= x >> 31;
    return x;
}

// Multiply-fold: the full 128-bit product of a and b, its high and low halves xored. fold64_pieces builds it
// from 32-bit pieces; fold64 is one multiply where the compiler has a 64x64->128 one, the pieces elsewhere (the
// same value everywhere). Pure functions, thread-safe.
constexpr std::uint64_t fold64_pieces(std::uint64_t a, std::uint64_t b) noexcept {
    const std::uint64_t a_lo = a & 0xffffffffu, a_hi = a >> 32, b_lo = b & 0xffffffffu, b_hi = b >> 32;
    const std::uint64_t ll = a_lo * b_lo, lh = a_lo * b_hi, hl = a_hi * b_lo, hh = a_hi * b_hi;
    const std::uint64_t mid = (ll >> 32) + (lh & 0xffffffffu) + (hl & 0xffffffffu);
    const std::uint64_t lo = (mid << 32) | (ll & 0xffffffffu);
    const std::uint64_t hi = hh + (lh >> 32) + (hl >> 32) + (mid >> 32);
    return lo ^ hi;
}
constexpr std::uint64_t fold64(std::uint64_t a, std::uint64_t b) noexcept {
#if defined(__SIZEOF_INT128__)
    __extension__ typedef unsigned __int128 u128;
    const u128 p = static_cast<u128>(a) * b;
    return static_cast<std::uint64_t>(p) ^ static_cast<std::uint64_t>(p >> 64);
#else
    return fold64_pieces(a, b);
#endif
}

// v, opaque to constant folding: a loop that adds it keeps it in a register (or one stack slot) instead of
// re-creating a 64-bit immediate every iteration. The value is unchanged.
inline std::uint64_t opaque(std::uint64_t v) noexcept {
#if defined(__GNUC__) || defined(__clang__)
    __asm__("" : "+r"(v));
#endif
    return v;
}

// Hash of 64 bytes (8 words), e.g. one TLAS instance record: four independent multiply-folds (a multiply per
// word pair, no dependent chain), summed, then mix64. Pure function, thread-safe.
inline std::uint64_t hash_words8(const std::uint64_t (&w)[8]) noexcept {
    const std::uint64_t h = fold64(w[0] ^ 0xa0761d6478bd642full, w[1] ^ 0xe7037ed1a0b428dbull) +
                            fold64(w[2] ^ 0x8ebc6af09c88c6e3ull, w[3] ^ 0x589965cc75374cc3ull) +
                            fold64(w[4] ^ 0x1d8e4e27c47d124full, w[5] ^ 0x9e3779b97f4a7c15ull) +
                            fold64(w[6] ^ 0xbf58476d1ce4e5b9ull, w[7] ^ 0x94d049bb133111ebull);
    return mix64(h);
}

// Open-addressing map from uint64 keys to uint32 values with linear probing and backward-shift deletion (no
// tombstones, so lookups never degrade). find() never allocates; insert() allocates only when the table grows past
// max_load_percent. Capacity is a power of two. Not thread-safe; one writer, no concurrent readers.
class flat_u64_map {
public:
    static constexpr std::uint32_t npos = 0xFFFFFFFFu;
    // Growth threshold: the table doubles before more than this percentage of its slots are full.
    static constexpr std::size_t max_load_percent = 50;
    static constexpr std::size_t min_capacity = 16;

    // Value stored under key, or npos. O(1) expected, allocation-free.
    std::uint32_t find(std::uint64_t key) const noexcept {
        if (slots_.empty()) return npos;
        for (std::size_t i = mix64(key) & mask_;; i = (i + 1) & mask_) {
            const slot& s = slots_[i];
            if (s.value == npos) return npos;
            if (s.key == key) return s.value;
        }
    }

    // Inserts or overwrites key -> value (value must not be npos).
    void insert_or_assign(std::uint64_t key, std::uint32_t value) {
        RTAS_ASSERT(value != npos, "npos is reserved");
        if ((size_ + 1) * 100 > slots_.size() * max_load_percent) grow();
        for (std::size_t i = mix64(key) & mask_;; i = (i + 1) & mask_) {
            slot& s = slots_[i];
            if (s.value == npos) {
                s = slot{key, value};
                ++size_;
                return;
            }
            if (s.key == key) {
                s.value = value;
                return;
            }
        }
    }

    // Removes key; returns whether it was present. Allocation-free.
    bool erase(std::uint64_t key) noexcept {
        if (slots_.empty()) return false;
        std::size_t i = mix64(key) & mask_;
        for (;; i = (i + 1) & mask_) {
            if (slots_[i].value == npos) return false;
            if (slots_[i].key == key) break;
        }
        // Backward-shift: pull later members of the probe run into the hole.
        std::size_t hole = i;
        for (std::size_t j = (hole + 1) & mask_;; j = (j + 1) & mask_) {
            if (slots_[j].value == npos) break;
            const std::size_t home = mix64(slots_[j].key) & mask_;
            // Move j into the hole if its home is not cyclically within (hole, j].
            const bool stays = hole <= j ? (hole < home && home <= j) : (hole < home || home <= j);
            if (!stays) {
                slots_[hole] = slots_[j];
                hole = j;
            }
        }
        slots_[hole] = slot{};
        --size_;
        return true;
    }

    std::size_t size() const noexcept { return size_; }
    bool empty() const noexcept { return size_ == 0; }
    // Empties the map, keeping its storage.
    void clear() noexcept {
        for (slot& s : slots_) s = slot{};
        size_ = 0;
    }
    // Makes room for n keys without further growth.
    void reserve(std::size_t n) {
        while (n * 100 > slots_.size() * max_load_percent) grow();
    }

private:
    struct slot {
        std::uint64_t key = 0;
        std::uint32_t value = npos;
    };

    // The new table is allocated before the old one is touched: a bad_alloc leaves the map as it was.
    void grow() {
        const std::size_t cap = slots_.empty() ? min_capacity : slots_.size() * 2;
        std::vector<slot> old(cap, slot{});
        old.swap(slots_);
        mask_ = cap - 1;
        size_ = 0;
        for (const slot& s : old)
            if (s.value != npos) insert_or_assign(s.key, s.value);
    }

    std::vector<slot> slots_;
    std::size_t size_ = 0;
    std::size_t mask_ = 0;
};

} // namespace rtas::detail

#endif // RTAS_DETAIL_HASH_HPP
