#ifndef RTAS_DETAIL_MORTON_HPP
#define RTAS_DETAIL_MORTON_HPP

// Internal: 63-bit Morton codes and a stable LSD radix sort of (key, index) pairs. Not part of the public API.

#include <array>
#include <cstddef>
#include <cstdint>
#include <utility>
#include <vector>

#include "rtas/config.hpp"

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

// morton_spread of every 11-bit value (16 KiB, built at compile time): two lookups spread 21 bits.
inline constexpr std::uint32_t morton_lut_bits = 11;
inline constexpr std::array<std::uint64_t, std::size_t(1) << morton_lut_bits> morton_lut = [] {
    std::array<std::uint64_t, std::size_t(1) << morton_lut_bits> t{};
    for (std::size_t i = 0; i < t.size(); ++i) t[i] = morton_spread(i);
    return t;
}();

// Same value as morton_spread, through the table.
inline std::uint64_t morton_spread_lut(std::uint32_t v) noexcept {
    constexpr std::uint32_t low = (1u << morton_lut_bits) - 1;
    v &= 0x1fffffu;
    return morton_lut[v & low] | morton_lut[v >> morton_lut_bits] << (3 * morton_lut_bits);
}

// Same value as morton3, through the table (the packer's hot path).
inline std::uint64_t morton3_lut(std::uint32_t x, std::uint32_t y, std::uint32_t z) noexcept {
    return morton_spread_lut(x) | morton_spread_lut(y) << 1 | morton_spread_lut(z) << 2;
}

inline constexpr std::uint32_t radix_digit_bits = 11;
inline constexpr std::uint32_t radix_passes = (64 + radix_digit_bits - 1) / radix_digit_bits; // 6
inline constexpr std::size_t radix_buckets = std::size_t(1) << radix_digit_bits;

// Per-thread digit counters of all passes (allocated once per thread, 48 KiB).
inline std::vector<std::uint32_t>& counts_scratch() {
    thread_local std::vector<std::uint32_t> counts;
    return counts;
}

// Sorts keys ascending, permuting idx alongside, stably (equal keys keep their order). tmp_keys/tmp_idx are
// caller-owned scratch reused across calls (resized, so no allocation once they are large enough). 11-bit digits;
// the histograms of all six digits are counted in one read of the keys, and passes whose digit is the same for
// every key are skipped. At most 2^32 - 1 pairs (the indices are 32-bit).
inline void radix_sort_pairs(std::vector<std::uint64_t>& keys, std::vector<std::uint32_t>& idx,
                             std::vector<std::uint64_t>& tmp_keys, std::vector<std::uint32_t>& tmp_idx) {
    const std::size_t n = keys.size();
    if (n < 2) return;
    RTAS_ASSERT(n < (std::size_t(1) << 32) && idx.size() == n, "radix_sort_pairs: sizes");
    tmp_keys.resize(n);
    tmp_idx.resize(n);
    std::uint64_t* src_k = keys.data();
    std::uint32_t* src_i = idx.data();
    std::uint64_t* dst_k = tmp_keys.data();
    std::uint32_t* dst_i = tmp_idx.data();
    bool in_tmp = false;
    constexpr std::uint64_t digit_mask = radix_buckets - 1;
    std::vector<std::uint32_t>& count = counts_scratch();
    count.assign(radix_passes * radix_buckets, 0);
    std::uint32_t* const c = count.data();
    for (std::size_t i = 0; i < n; ++i) {
        const std::uint64_t k = src_k[i];
        for (std::uint32_t p = 0; p < radix_passes; ++p) ++c[p * radix_buckets + ((k >> (p * radix_digit_bits)) & digit_mask)];
    }
    for (std::uint32_t p = 0; p < radix_passes; ++p) {
        const std::uint32_t shift = p * radix_digit_bits;
        std::uint32_t* const cp = c + p * radix_buckets;
        if (cp[(src_k[0] >> shift) & digit_mask] == n) continue; // every key has this digit
        std::uint32_t sum = 0;
        for (std::size_t b = 0; b < radix_buckets; ++b) {
            const std::uint32_t c0 = cp[b];
            cp[b] = sum;
            sum += c0;
        }
        for (std::size_t i = 0; i < n; ++i) {
            const std::uint64_t k = src_k[i];
            const std::uint32_t d = cp[(k >> shift) & digit_mask]++;
            dst_k[d] = k;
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
