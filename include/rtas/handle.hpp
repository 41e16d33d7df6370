#ifndef RTAS_HANDLE_HPP
#define RTAS_HANDLE_HPP

// Dense generational handles: {index, generation} into a table of slots. O(1) access; trivially copyable; a
// handle is stale forever once its slot is freed (the slot's generation moves on), which every API detects, so a
// stale handle never names the slot's next occupant. A slot whose generation has taken all 2^32 values is retired
// (never reused: detail::advance_generation), so that a generation never wraps round to one an old handle carries.
// blas_handle names a BLAS cache entry, instance_handle a retained instance; the tag keeps the two apart.

#include <cstdint>

namespace rtas {

struct blas_handle_tag;
struct instance_handle_tag;

template <class Tag>
struct generational_handle {
    static constexpr std::uint32_t invalid_index = 0xFFFFFFFFu;
    std::uint32_t index = invalid_index;
    std::uint32_t generation = 0;

    constexpr bool valid() const noexcept { return index != invalid_index; }
    friend constexpr bool operator==(const generational_handle&, const generational_handle&) = default;
};

// Dense handle of a BLAS cache entry (rtas/blas_cache.hpp).
using blas_handle = generational_handle<blas_handle_tag>;
// Dense handle of a retained instance (rtas/instance_set.hpp).
using instance_handle = generational_handle<instance_handle_tag>;

namespace detail {
// Whether h names a live slot of `slots`, a random-access range of elements with `live` and `generation` members.
template <class Slots, class Tag>
constexpr bool names_live_slot(const Slots& slots, generational_handle<Tag> h) noexcept {
    return h.index < slots.size() && slots[h.index].live && slots[h.index].generation == h.generation;
}
// A slot is freed: its generation moves on, so that every handle to it is stale from now on. Returns whether the
// slot may take another occupant: false when the generation is the last one (0xFFFFFFFF), which it keeps. The
// caller then retires the slot -- never puts it back on its free list -- since the next value would wrap to 0,
// which its first occupant's handles carry. (A retired slot costs its table one entry per 2^32 occupants.)
[[nodiscard]] constexpr bool advance_generation(std::uint32_t& generation) noexcept {
    if (generation == 0xFFFFFFFFu) return false;
    ++generation;
    return true;
}
// The handle as one 64-bit value (generation in the high half), e.g. a map key.
template <class Tag>
constexpr std::uint64_t handle_bits(generational_handle<Tag> h) noexcept {
    return std::uint64_t(h.generation) << 32 | h.index;
}
} // namespace detail

} // namespace rtas

#endif // RTAS_HANDLE_HPP
