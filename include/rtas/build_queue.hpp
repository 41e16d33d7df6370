#ifndef RTAS_BUILD_QUEUE_HPP
#define RTAS_BUILD_QUEUE_HPP

// Frame-sliced BLAS build queue: dedup by handle, cancel, priority with aging, a per-frame budget in builds,
// triangles and bytes (the seed counts meshes only: seed defect 9), and bounded retries.
//
// Order: highest effective priority first, effective = priority + aging_per_frame * (frame - enqueued_frame);
// ties go first-come first-served. With aging_per_frame > 0 every job eventually outranks any newer job, so none
// starves. A slice takes jobs in that order while they fit the budget and stops at the first that does not (no
// skipping ahead, which would starve big jobs); a job larger than the whole budget goes alone, so every slice with
// a pending job makes progress.
// Handles are dense {index, generation} (Handle needs members index and generation, e.g. blas_handle): a push with a
// newer generation replaces the old job (its entry was removed and re-requested); next_slice(.., is_live) drops jobs
// whose entry was removed meanwhile. Steady state (no growth of the peak job count) is allocation-free.
// Not thread-safe: one owner thread.

#include <concepts>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <span>
#include <utility>
#include <vector>

#include "rtas/blas_cache.hpp"
#include "rtas/config.hpp"
#include "rtas/fwd.hpp"

namespace rtas {

// One build: which entry, how big (for the budget), how urgent. Filled by the caller from blas_lookup.
struct build_job {
    blas_handle handle{};
    std::uint64_t triangles = 0;
    std::uint64_t bytes = 0;
    std::uint32_t priority = 0;       // higher first
    std::uint32_t attempts = 0;       // failed builds so far (managed by the queue)
    std::uint64_t enqueued_frame = 0; // set by push (kept across retries, so a retried job keeps its age)
};

// Per-frame build budget. Each limit of 0 means unlimited. A slice never exceeds a limit except when its first job
// alone does (that job goes alone).
struct build_budget {
    std::uint32_t max_builds = 0;    // BLAS builds per slice (the seed: 1)
    std::uint64_t max_triangles = 0; // sum of job triangles per slice
    std::uint64_t max_bytes = 0;     // sum of job bytes per slice (BLAS + scratch estimate)
};

struct build_queue_create_info {
    // Builds tried per job: after this many failures report_failure answers gave_up. At least 1.
    std::uint32_t max_attempts = 3;
    // Priority units a waiting job gains per frame; 0 disables aging (strict priority, low priorities may starve).
    std::uint32_t aging_per_frame = 1;
    // Jobs reserved up front.
    std::size_t initial_capacity = 0;
};

enum class push_result : std::uint8_t {
    queued,    // new job
    replaced,  // a job with an older generation of the same index was replaced
    duplicate, // already queued (priority raised to the higher of the two)
};
enum class failure_result : std::uint8_t { requeued, gave_up };

template <class Handle>
class basic_build_queue {
    static_assert(requires(Handle h) {
        { h.index } -> std::convertible_to<std::uint32_t>;
        { h.generation } -> std::convertible_to<std::uint32_t>;
    }, "rtas::basic_build_queue<Handle>: Handle needs uint32 members index and generation");

public:
    using handle_type = Handle;

    explicit basic_build_queue(const build_queue_create_info& info = {}) : info_(info) {
        RTAS_ASSERT(info.max_attempts >= 1, "max_attempts must be at least 1");
        heap_.reserve(info.initial_capacity);
        slice_.reserve(info.initial_capacity);
    }

    // Queues job at `frame` (dedup by handle). O(log n); allocates only when the peak job count grows.
    push_result push(build_job job, std::uint64_t frame) {
        RTAS_ASSERT(job.handle.valid(), "push: invalid handle");
        const std::uint32_t idx = job.handle.index;
        if (idx >= pos_.size()) pos_.resize(std::size_t(idx) + 1);
        position& p = pos_[idx];
        if (p.heap != npos) {
            node& n = heap_[p.heap];
            if (p.generation == job.handle.generation) {
                if (job.priority > n.job.priority) {
                    n.job.priority = job.priority;
                    n.score = score(n.job);
                    sift_up(p.heap);
                }
                return push_result::duplicate;
            }
            erase_at(p.heap);
            insert(job, frame);
            return push_result::replaced;
        }
        insert(job, frame);
        return push_result::queued;
    }

    // Removes h's job if queued (same generation). O(log n). Returns whether one was removed.
    bool cancel(handle_type h) {
        if (!contains(h)) return false;
        erase_at(pos_[h.index].heap);
        return true;
    }
    bool contains(handle_type h) const noexcept {
        return h.index < pos_.size() && pos_[h.index].heap != npos && pos_[h.index].generation == h.generation;
    }

    // The jobs to build this frame, removed from the queue, best first, within budget (see the header comment).
    // is_live(handle) -> bool drops jobs whose entry went away (e.g. [&](blas_handle h){ return
    // cache.wants_build(h); }). The span stays valid until the next non-const call.
    template <class IsLive>
    std::span<const build_job> next_slice(const build_budget& budget, std::uint64_t frame, IsLive&& is_live) {
        frame_ = frame;
        slice_.clear();
        std::uint64_t tris = 0, bytes = 0;
        while (!heap_.empty()) {
            const build_job& top = heap_[0].job;
            if (!is_live(top.handle)) {
                ++dropped_;
                erase_at(0);
                continue;
            }
            const bool fits = (budget.max_builds == 0 || slice_.size() + 1 <= budget.max_builds) &&
                              (budget.max_triangles == 0 || tris + top.triangles <= budget.max_triangles) &&
                              (budget.max_bytes == 0 || bytes + top.bytes <= budget.max_bytes);
            if (!fits && !slice_.empty()) break;
            tris += top.triangles;
            bytes += top.bytes;
            slice_.push_back(top);
            erase_at(0);
            if (!fits) break; // an oversized job goes alone
        }
        return slice_;
    }
    std::span<const build_job> next_slice(const build_budget& budget, std::uint64_t frame) {
        return next_slice(budget, frame, [](const handle_type&) { return true; });
    }

    // A job of a slice failed: requeue it (attempts + 1, original age kept) unless it has reached max_attempts.
    failure_result report_failure(build_job job, std::uint64_t frame) {
        ++job.attempts;
        if (job.attempts >= info_.max_attempts) {
            ++gave_up_;
            return failure_result::gave_up;
        }
        const std::uint64_t age = job.enqueued_frame;
        push(job, frame);
        if (contains(job.handle)) { // keep the original age
            node& n = heap_[pos_[job.handle.index].heap];
            n.job.enqueued_frame = age;
            n.job.attempts = job.attempts;
            n.score = score(n.job);
            sift_up(pos_[job.handle.index].heap);
        }
        return failure_result::requeued;
    }

    std::size_t size() const noexcept { return heap_.size(); }
    bool empty() const noexcept { return heap_.empty(); }
    void clear() noexcept {
        for (const node& n : heap_) pos_[n.job.handle.index].heap = npos;
        heap_.clear();
    }
    // Jobs dropped by next_slice because is_live said no.
    std::uint64_t dropped_count() const noexcept { return dropped_; }
    // Jobs that reached max_attempts.
    std::uint64_t gave_up_count() const noexcept { return gave_up_; }
    const build_queue_create_info& info() const noexcept { return info_; }
    // Effective priority of a queued job at frame (for diagnostics and tests).
    std::int64_t effective_priority(const build_job& j, std::uint64_t frame) const noexcept {
        return std::int64_t(j.priority) + std::int64_t(info_.aging_per_frame) * (std::int64_t(frame) - std::int64_t(j.enqueued_frame));
    }

private:
    static constexpr std::uint32_t npos = std::numeric_limits<std::uint32_t>::max();
    struct node {
        build_job job;
        std::int64_t score; // effective priority minus aging * current frame: constant while queued
        std::uint64_t seq;  // FIFO tie-break
    };
    struct position {
        std::uint32_t generation = 0;
        std::uint32_t heap = npos;
    };

    std::int64_t score(const build_job& j) const noexcept {
        return std::int64_t(j.priority) - std::int64_t(info_.aging_per_frame) * std::int64_t(j.enqueued_frame);
    }
    static bool before(const node& a, const node& b) noexcept {
        return a.score != b.score ? a.score > b.score : a.seq < b.seq;
    }

    void insert(build_job job, std::uint64_t frame) {
        job.enqueued_frame = frame;
        heap_.push_back(node{job, score(job), seq_++});
        const std::uint32_t at = static_cast<std::uint32_t>(heap_.size() - 1);
        pos_[job.handle.index] = position{job.handle.generation, at};
        sift_up(at);
    }
    void erase_at(std::uint32_t at) {
        pos_[heap_[at].job.handle.index].heap = npos;
        const std::uint32_t last = static_cast<std::uint32_t>(heap_.size() - 1);
        if (at != last) {
            heap_[at] = heap_[last];
            pos_[heap_[at].job.handle.index].heap = at;
            heap_.pop_back();
            sift_down(at);
            sift_up(at);
        } else {
            heap_.pop_back();
        }
    }
    void place(std::uint32_t at, const node& n) {
        heap_[at] = n;
        pos_[n.job.handle.index].heap = at;
    }
    void sift_up(std::uint32_t at) {
        const node n = heap_[at];
        while (at > 0) {
            const std::uint32_t parent = (at - 1) / 2;
            if (!before(n, heap_[parent])) break;
            place(at, heap_[parent]);
            at = parent;
        }
        place(at, n);
    }
    void sift_down(std::uint32_t at) {
        const node n = heap_[at];
        const std::size_t size = heap_.size();
        for (;;) {
            std::size_t child = std::size_t(at) * 2 + 1;
            if (child >= size) break;
            if (child + 1 < size && before(heap_[child + 1], heap_[child])) ++child;
            if (!before(heap_[child], n)) break;
            place(at, heap_[child]);
            at = static_cast<std::uint32_t>(child);
        }
        place(at, n);
    }

    build_queue_create_info info_;
    std::vector<node> heap_;
    std::vector<position> pos_; // by handle index
    std::vector<build_job> slice_;
    std::uint64_t seq_ = 0;
    std::uint64_t frame_ = 0;
    std::uint64_t dropped_ = 0;
    std::uint64_t gave_up_ = 0;
};

} // namespace rtas

#endif // RTAS_BUILD_QUEUE_HPP
