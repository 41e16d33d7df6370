#ifndef RTAS_BLAS_CACHE_POLICY_HPP
#define RTAS_BLAS_CACHE_POLICY_HPP

// Eviction policies of the BLAS cache. basic_blas_cache::begin_frame walks the ready entries that no frame in
// flight uses, least recently used first, while the policy's wants_eviction(frame) holds, evicting each entry for
// which may_evict(frame, entry) is true; the first false ends the walk (the candidates only get younger). A policy
// is a movable value with those two const functions (rtas::blas_cache_policy); keep_all_policy and lru_policy are
// provided. Policies see counts and frame numbers only, never a mesh or a payload.

#include <concepts>
#include <cstddef>
#include <cstdint>

namespace rtas {

// What a policy sees of the cache at begin_frame.
struct policy_frame {
    std::uint64_t frame = 0;           // the frame being started
    std::uint64_t completed_frame = 0; // every frame <= this has completed on the GPU
    std::uint64_t resident_bytes = 0;  // sum of bytes of ready entries
    std::size_t entry_count = 0;
};
// What a policy sees of one eviction candidate (ready, not pinned by a frame in flight).
struct policy_entry {
    std::uint64_t key = 0;
    std::uint64_t bytes = 0;
    std::uint64_t last_used = 0;
    bool deformable = false;
};

// A cache policy: wants_eviction and may_evict, as the walk above calls them.
template <class P>
concept blas_cache_policy = std::movable<P> && requires(const P& p, const policy_frame& f, const policy_entry& e) {
    { p.wants_eviction(f) } -> std::convertible_to<bool>;
    { p.may_evict(f, e) } -> std::convertible_to<bool>;
};

// Never evicts: entries live until removed.
struct keep_all_policy {
    constexpr bool wants_eviction(const policy_frame&) const noexcept { return false; }
    constexpr bool may_evict(const policy_frame&, const policy_entry&) const noexcept { return false; }
};

// Least-recently-used under a byte budget: while resident bytes exceed byte_budget, evict the least recently used
// entry that has been idle for at least min_idle_frames frames. Entries referenced by a frame still in flight are
// never offered (pinned), whatever the budget.
struct lru_policy {
    std::uint64_t byte_budget = 512ull << 20;  // resident BLAS bytes the cache aims to stay under
    std::uint64_t min_idle_frames = 8;         // frames an entry must go unused before it may be evicted
                                               // (UINT64_MAX: never by age)

    constexpr bool wants_eviction(const policy_frame& f) const noexcept { return f.resident_bytes > byte_budget; }
    constexpr bool may_evict(const policy_frame& f, const policy_entry& e) const noexcept {
        return e.last_used <= f.frame && f.frame - e.last_used >= min_idle_frames; // never wraps
    }
};

} // namespace rtas

#endif // RTAS_BLAS_CACHE_POLICY_HPP
