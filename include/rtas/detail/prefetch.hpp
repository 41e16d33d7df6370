#ifndef RTAS_DETAIL_PREFETCH_HPP
#define RTAS_DETAIL_PREFETCH_HPP

// Internal: a read prefetch hint. Not part of the public API.

namespace rtas::detail {

// Asks the CPU to bring the cache line holding p closer (__builtin_prefetch on GCC and Clang; nothing elsewhere).
// Never faults, whatever p is; only a hint. Always inlined with GCC: a call to it, left for the inliner's later
// passes, is seen as a call without effects and deleted (GCC 12 dropped every prefetch of a pass compiled twice,
// for the baseline and the AVX2 target).
#if defined(__GNUC__) || defined(__clang__)
[[gnu::always_inline]] inline void prefetch(const void* p) noexcept {
    __builtin_prefetch(p);
}
#else
inline void prefetch(const void* p) noexcept { (void)p; }
#endif

} // namespace rtas::detail

#endif // RTAS_DETAIL_PREFETCH_HPP
