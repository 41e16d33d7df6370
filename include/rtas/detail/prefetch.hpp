#ifndef RTAS_DETAIL_PREFETCH_HPP
#define RTAS_DETAIL_PREFETCH_HPP

// Internal: a read prefetch hint. Not part of the public API.

namespace rtas::detail {

// Asks the CPU to bring the cache line holding p closer (__builtin_prefetch on GCC and Clang; nothing elsewhere).
// Never faults, whatever p is; only a hint. Always inlined: GCC 12 emitted none of the instance set's slot-pass
// prefetches once that pass was compiled for two targets (baseline and AVX2) and this was a plain inline function.
#if defined(__GNUC__) || defined(__clang__)
[[gnu::always_inline]] inline void prefetch(const void* p) noexcept {
    __builtin_prefetch(p);
}
#else
inline void prefetch(const void* p) noexcept { (void)p; }
#endif

} // namespace rtas::detail

#endif // RTAS_DETAIL_PREFETCH_HPP
