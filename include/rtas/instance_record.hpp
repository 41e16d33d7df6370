#ifndef RTAS_INSTANCE_RECORD_HPP
#define RTAS_INSTANCE_RECORD_HPP

// One TLAS instance as the GPU reads it: 64 bytes, bit-for-bit VkAccelerationStructureInstanceKHR (and
// D3D12_RAYTRACING_INSTANCE_DESC), checked by static_asserts below, and the bit widths that bound its packed
// fields, and the checks every record's values pass (fields in range here; the finite transform, detail::finite and
// detail::all_finite, in detail/transform_rows.hpp, included). The TLAS packer and the
// retained instance set write these records; the TLAS builders upload them unchanged.

#include <array>
#include <bit>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>

#include <vulkan/vulkan_core.h>

#include "rtas/config.hpp"
#include "rtas/detail/transform_rows.hpp" // finite, all_finite
#include "rtas/transform.hpp"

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
#if defined(__GNUC__) && !defined(__clang__) // constexpr bit_cast of bit-fields (the packer writes them as one word)
static_assert([] {
    instance_record r{};
    r.custom_index = 1;
    r.mask = 2;
    r.sbt_offset = 3;
    r.flags = 4;
    const auto w = std::bit_cast<std::array<std::uint64_t, 8>>(r);
    return w[6] == (1ull | 2ull << 24 | 3ull << 32 | 4ull << 56);
}(), "instance_record bit-fields: first declared must be the low bits");
#endif

namespace detail {
// Whether the four packed fields fit their bit widths. Branch-free: one test of the bits above each width.
constexpr bool fields_in_range(std::uint64_t custom, std::uint64_t mask, std::uint64_t sbt,
                               std::uint64_t flags) noexcept {
    static_assert(instance_custom_index_bits == instance_sbt_offset_bits && instance_mask_bits == instance_flags_bits,
                  "fields_in_range: pairs of fields share a width; test each field on its own if that changes");
    return ((custom | sbt) >> instance_custom_index_bits | (mask | flags) >> instance_mask_bits) == 0;
}
// The four bit-fields as the one 8-byte word that precedes blas_address (first declared in the low bits, as the
// static_assert above pins). Values must be in range.
constexpr std::uint64_t fields_word(std::uint64_t custom, std::uint64_t mask, std::uint64_t sbt,
                                    std::uint64_t flags) noexcept {
    return custom | mask << instance_custom_index_bits | (sbt | flags << instance_sbt_offset_bits) << 32;
}
} // namespace detail

} // namespace rtas

#endif // RTAS_INSTANCE_RECORD_HPP
