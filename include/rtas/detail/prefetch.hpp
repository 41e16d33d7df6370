#ifndef RTAS_DETAIL_PREFETCH_HPP
#define RTAS_DETAIL_PREFETCH_HPP

// Internal: a read prefetch hint. Not part of the public API.

namespace rtas::detail {

// Asks the CPU to bring the cache line holding p closer (__builtin_prefetch on GCC and Clang; nothing elsewhere).
// Never faults, whatever p is; only a hint.
inline void prefetch(const void* p) noexcept {
#if defined(__GNUC__) || defined(__clang__)
    __builtin_prefetch(p);
#else
    (void)p;
#endif
}

} // namespace rtas::detail

#endif // RTAS_DETAIL_PREFETCH_HPP
