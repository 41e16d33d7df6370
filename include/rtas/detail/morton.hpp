#ifndef RTAS_DETAIL_MORTON_HPP
#define RTAS_DETAIL_MORTON_HPP

// Internal: 63-bit Morton codes and a stable LSD radix sort of (key, index) pairs. Not part of the public API.

#include <array>
#include <cstddef>
#include <cstdint>
#include <vector>

namespace rtas::detail {

// Bits per axis of a Morton code (3 * 21 = 63 bits).
inline constexpr std::uint32_t morton_bits_per_axis = 21;

// Spreads the low 21 bits of v so that bit i lands on bit 3i.
constexpr std::uint64_t morton_spread(std::uint64_t v) noexcept {
    v &= 0x1fffffull;
    v = (v | v << 32) & 0x1f00000000ffffull;
    v = (v | v << 16) & 0x1f0000ff0000ffull;
    v = (v | v << 8) & 0x100f00f00f00f00full;
    v = (v | v << 4) & 0x10c30c30c30c30c3ull;
    v = (v | v << 2) & 0x1249249249249249ull;
    return v;
}

constexpr std::uint64_t morton3(std::uint32_t x, std::uint32_t y, std::uint32_t z) noexcept {
    return morton_spread(x) | morton_spread(y) << 1 | morton_spread(z) << 2;
}

// Per-thread digit counters (allocated once per thread).
inline std::vector<std::size_t>& counts_scratch() {
    thread_local std::vector<std::size_t> counts;
    return counts;
}

// Sorts keys ascending, permuting idx alongside, stably (equal keys keep their order). tmp_keys/tmp_idx are
// caller-owned scratch reused across calls (resized, so no allocation once they are large enough). 11-bit digits;
// passes whose digit is the same for every key are skipped.
inline void radix_sort_pairs(std::vector<std::uint64_t>& keys, std::vector<std::uint32_t>& idx,
                             std::vector<std::uint64_t>& tmp_keys, std::vector<std::uint32_t>& tmp_idx) {
    const std::size_t n = keys.size();
    if (n < 2) return;
    tmp_keys.resize(n);
    tmp_idx.resize(n);
    std::uint64_t* src_k = keys.data();
    std::uint32_t* src_i = idx.data();
    std::uint64_t* dst_k = tmp_keys.data();
    std::uint32_t* dst_i = tmp_idx.data();
    bool in_tmp = false;
    constexpr std::uint32_t digit_bits = 11;
    constexpr std::uint64_t digit_mask = (1u << digit_bits) - 1;
    std::vector<std::size_t>& count = counts_scratch();
    for (std::uint32_t shift = 0; shift < 64; shift += digit_bits) {
        count.assign(std::size_t(1) << digit_bits, 0);
        for (std::size_t i = 0; i < n; ++i) ++count[(src_k[i] >> shift) & digit_mask];
        if (count[(src_k[0] >> shift) & digit_mask] == n) continue; // every key has this digit
        std::size_t sum = 0;
        for (std::size_t& c : count) {
            const std::size_t c0 = c;
            c = sum;
            sum += c0;
        }
        for (std::size_t i = 0; i < n; ++i) {
            const std::size_t d = count[(src_k[i] >> shift) & digit_mask]++;
            dst_k[d] = src_k[i];
            dst_i[d] = src_i[i];
        }
        std::swap(src_k, dst_k);
        std::swap(src_i, dst_i);
        in_tmp = !in_tmp;
    }
    if (in_tmp) {
        keys.swap(tmp_keys);
        idx.swap(tmp_idx);
    }
}

} // namespace rtas::detail

#endif // RTAS_DETAIL_MORTON_HPP
