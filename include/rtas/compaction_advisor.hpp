#ifndef RTAS_COMPACTION_ADVISOR_HPP
#define RTAS_COMPACTION_ADVISOR_HPP

// Whether compaction pays on this device, learned from what it measured: the compacted size against the original
// size of every compacted-size query read (copied or skipped). While the measured saving is at or above
// min_saving, every build asks for compaction; below it (a driver whose compacted size equals the original saves
// 0%), builds stop asking (no ALLOW_COMPACTION, no query, no copy), except one build in every sample_every, which
// keeps measuring so that a device or a scene where compaction starts to pay turns it back on. Until min_samples
// queries were read, every build asks (the first samples). Pure arithmetic: no Vulkan. Not thread-safe.

#include <cstdint>

namespace rtas {

struct compaction_advisor_create_info {
    // Turn compaction off below this measured saving (1 - compacted / original bytes). 0 never turns it off.
    double min_saving = 0.02;
    // Queries read before the advice may say no.
    std::uint32_t min_samples = 16;
    // While off, one build in this many still asks for compaction (rare sampling). 0: none (off stays off).
    std::uint32_t sample_every = 64;
    // Weight kept by the older samples at each new one (1: all samples weigh the same). In (0, 1].
    double decay = 0.99;
};

class compaction_advisor {
public:
    explicit constexpr compaction_advisor(const compaction_advisor_create_info& info = {}) noexcept : info_(info) {}

    // One query read: the original structure's bytes and its compacted size (a size of 0 or above the original,
    // which drivers do not report for a valid query, is ignored).
    constexpr void add(std::uint64_t original, std::uint64_t compacted) noexcept {
        if (original == 0 || compacted == 0 || compacted > original) return;
        before_ = before_ * info_.decay + static_cast<double>(original);
        after_ = after_ * info_.decay + static_cast<double>(compacted);
        ++samples_;
    }
    // Sums of many queries at once (e.g. one frame's): `count` queries, `original` and `compacted` bytes in all.
    constexpr void add_sum(std::uint32_t count, std::uint64_t original, std::uint64_t compacted) noexcept {
        if (count == 0 || original == 0 || compacted > original) return;
        double k = 1;
        for (std::uint32_t i = 0; i < count; ++i) k *= info_.decay;
        before_ = before_ * k + static_cast<double>(original);
        after_ = after_ * k + static_cast<double>(compacted);
        samples_ += count;
    }

    // The measured saving, 1 - compacted / original over the weighted samples; 0 before any.
    constexpr double saving() const noexcept { return before_ > 0 ? 1.0 - after_ / before_ : 0.0; }
    constexpr std::uint64_t samples() const noexcept { return samples_; }
    // Whether compaction is on: still sampling, or the measured saving is at least min_saving.
    constexpr bool enabled() const noexcept {
        return info_.min_saving <= 0 || samples_ < info_.min_samples || saving() >= info_.min_saving;
    }
    // Whether the next build should ask for compaction; counts the build. While enabled(): yes; otherwise one
    // build in sample_every.
    constexpr bool next_build() noexcept {
        if (enabled()) return true;
        ++builds_off_;
        return info_.sample_every != 0 && builds_off_ % info_.sample_every == 0;
    }
    // Builds that did not ask because compaction was off.
    constexpr std::uint64_t builds_without() const noexcept {
        return builds_off_ - (info_.sample_every == 0 ? 0 : builds_off_ / info_.sample_every);
    }
    constexpr const compaction_advisor_create_info& create_info() const noexcept { return info_; }

private:
    compaction_advisor_create_info info_;
    double before_ = 0, after_ = 0;
    std::uint64_t samples_ = 0;
    std::uint64_t builds_off_ = 0;
};

} // namespace rtas

#endif // RTAS_COMPACTION_ADVISOR_HPP
