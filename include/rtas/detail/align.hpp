#ifndef RTAS_DETAIL_ALIGN_HPP
#define RTAS_DETAIL_ALIGN_HPP

// Internal: rounding to a multiple. Not part of the public API.

#include <cstdint>

namespace rtas::detail {

// The smallest multiple of `alignment` that is >= v. Any alignment >= 1 (not only powers of two: Vulkan's
// alignments are powers of two, but a caller's granule need not be). alignment 0 is treated as 1.
constexpr std::uint64_t align_up(std::uint64_t v, std::uint64_t alignment) noexcept {
    if (alignment <= 1) return v;
    return (v + alignment - 1) / alignment * alignment;
}

} // namespace rtas::detail

#endif
