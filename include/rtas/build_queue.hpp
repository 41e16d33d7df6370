#ifndef RTAS_BUILD_QUEUE_HPP
#define RTAS_BUILD_QUEUE_HPP

// Frame-sliced BLAS build queue: dedup by handle, cancel, priority with aging, a per-frame budget in builds,
// triangles, bytes and a linear cost (predicted time), and bounded retries.
//
// Order: highest effective priority first, effective = priority + aging_per_frame * (frame - enqueued_frame);
// ties go first-come first-served. With aging_per_frame > 0 every job eventually outranks any newer job, so none
// starves. The arithmetic is well-defined for any frame numbers (timeline values, say): ages are taken relative to
// the frame the heap last filled from empty, and the aging term saturates at 2^62 (never reached with sane values).
// A slice takes jobs in that order while they fit the budget and stops at the first that does not (no skipping
// ahead, which would starve big jobs); a job larger than the whole budget goes alone, so every slice with a pending
// job makes progress.
// Failures come in three kinds (failure_kind_of maps an errc): bad input gives up at once; a transient failure (out
// of host or device memory) waits out an exponential backoff in frames without using an attempt, and shrinks the
// following slices (down to one job alone) until a slice passes; any other failure uses one of max_attempts.
// Handles are dense {index, generation} (Handle needs members index and generation, e.g. blas_handle): a push with a
// newer generation replaces the old job (its entry was removed and re-requested); next_slice(.., is_live) drops jobs
// whose entry was removed meanwhile. Steady state (no growth of the peak job count) is allocation-free.
// Not thread-safe: one owner thread.

#include <algorithm>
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
#include "rtas/result.hpp"

namespace rtas {

// One build: which entry, how big (for the budget), how urgent. Filled by the caller from blas_lookup.
struct build_job {
    blas_handle handle{};
    std::uint64_t triangles = 0;
    std::uint64_t bytes = 0;
    std::uint32_t priority = 0;       // higher first
    std::uint32_t attempts = 0;       // failed builds so far, transient ones excepted (managed by the queue)
    std::uint64_t enqueued_frame = 0; // set by push (kept across retries, so a retried job keeps its age)
    std::uint32_t transient_failures = 0;       // out-of-memory failures so far: the backoff's exponent (queue's)
    std::uint32_t transient_failures_alone = 0; // of which with the job alone in its slice (queue's)
};

// Per-frame build budget. Each limit of 0 means unlimited. A slice never exceeds a limit except when its first job
// alone does (that job goes alone).
struct build_budget {
    std::uint32_t max_builds = 0;    // BLAS builds per slice
    std::uint64_t max_triangles = 0; // sum of job triangles per slice
    std::uint64_t max_bytes = 0;     // sum of job bytes per slice (BLAS + scratch estimate)
    // A linear cost limit, e.g. predicted GPU nanoseconds (rtas::time_slice fills it from rtas::cost_model): a job
    // costs cost_per_build + cost_per_triangle * triangles, and the slice's sum stays within max_cost.
    double max_cost = 0;
    double cost_per_build = 0;
    double cost_per_triangle = 0;
};

// Counters over a build queue's lifetime (basic_build_queue::stats()).
struct build_queue_stats {
    std::uint64_t dropped = 0;    // jobs dropped by next_slice because is_live said no, or by report_failure
                                  // because a newer generation of their index was queued meanwhile
    std::uint64_t gave_up = 0;    // jobs given up on (bad input, max_attempts or max_transient_failures reached)
    std::uint64_t backed_off = 0; // transient failures that backed off
};

struct build_queue_create_info {
    // Builds tried per job: after this many failures report_failure answers gave_up. At least 1. Transient failures
    // (failure_kind::transient: out of memory) do not count; input errors give up at once.
    std::uint32_t max_attempts = 3;
    // Frames a job waits after its first transient failure before it may be built again; the wait doubles with each
    // further transient failure of that job, up to max_backoff_frames. 0 means no wait: retry at the next slice.
    std::uint32_t backoff_frames = 1;
    // The longest backoff wait, in frames. 0 means the wait stays backoff_frames (no doubling).
    std::uint32_t max_backoff_frames = 32;
    // Transient failures of a job built alone in its slice before report_failure gives up on it (failures in a
    // shared slice may be the slice's size, not the job's, and never count here). 0 (the default) means never give
    // up: the job keeps retrying every max_backoff_frames until memory comes back. A limit turns a long memory
    // shortage into a permanent failure (the mesh stays failed until removed and requested again).
    std::uint32_t max_transient_failures = 0;
    // After a transient failure the following slices hold at most half as many builds as the failed one (down to
    // one job alone), doubling back after each non-empty slice with no transient failure. false: budget only.
    bool shrink_on_transient = true;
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
enum class failure_result : std::uint8_t {
    requeued,  // queued again at once (failure_kind::other, attempts left)
    backed_off, // waiting out its backoff (failure_kind::transient); not built before then
    gave_up,   // dropped: bad input, max_attempts reached, or max_transient_failures reached alone
};

// failure_kind and failure_kind_of (rtas/result.hpp) sort a failed build.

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
        if (p.wait != npos) { // backing off
            build_job& w = waiting_[p.wait].job;
            if (p.generation == job.handle.generation) {
                w.priority = std::max(w.priority, job.priority);
                return push_result::duplicate;
            }
            erase_wait(p.wait);
            insert(job, frame);
            return push_result::replaced;
        }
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

    // Removes h's job if queued or backing off (same generation). O(log n). Returns whether one was removed.
    bool cancel(handle_type h) {
        if (!contains(h)) return false;
        if (pos_[h.index].wait != npos) erase_wait(pos_[h.index].wait);
        else erase_at(pos_[h.index].heap);
        return true;
    }
    // Whether h's job is queued or backing off.
    bool contains(handle_type h) const noexcept {
        return h.index < pos_.size() && (pos_[h.index].heap != npos || pos_[h.index].wait != npos) &&
               pos_[h.index].generation == h.generation;
    }
    // Whether h's job is waiting out a transient-failure backoff (not built before its frame comes).
    bool backing_off(handle_type h) const noexcept { return contains(h) && pos_[h.index].wait != npos; }

    // The jobs to build this frame, removed from the queue, best first, within budget (see the header comment) and
    // within slice_limit() after a transient failure. Jobs whose backoff ends at or before `frame` rejoin first.
    // is_live(handle) -> bool drops jobs whose entry went away (e.g. [&](blas_handle h){ return
    // cache.wants_build(h); }). The span stays valid until the next non-const call.
    template <class IsLive>
    std::span<const build_job> next_slice(const build_budget& budget, std::uint64_t frame, IsLive&& is_live) {
        frame_ = frame;
        for (std::size_t i = 0; i < waiting_.size();) {
            if (waiting_[i].ready_frame > frame) {
                ++i;
                continue;
            }
            const build_job j = waiting_[i].job;
            erase_wait(static_cast<std::uint32_t>(i));
            requeue(j);
        }
        // The last slice passed with no transient failure: let the limit grow back.
        if (limit_ != 0 && !slice_.empty() && !transient_since_slice_) limit_ = limit_ >= (1u << 15) ? 0 : limit_ * 2;
        transient_since_slice_ = false;
        slice_.clear();
        const std::uint32_t max_builds = limit_ == 0 ? budget.max_builds
                                         : budget.max_builds == 0 ? limit_
                                                                  : std::min(limit_, budget.max_builds);
        std::uint64_t tris = 0, bytes = 0;
        double cost = 0;
        while (!heap_.empty()) {
            const build_job& top = heap_[0].job;
            if (!is_live(top.handle)) {
                ++stats_.dropped;
                erase_at(0);
                continue;
            }
            // tris <= max_triangles and bytes <= max_bytes here (only a job that fits is followed by another), so
            // the differences cannot wrap; a sum could, for a huge estimate.
            const bool fits = (max_builds == 0 || slice_.size() + 1 <= max_builds) &&
                              (budget.max_triangles == 0 || top.triangles <= budget.max_triangles - tris) &&
                              (budget.max_bytes == 0 || top.bytes <= budget.max_bytes - bytes) &&
                              (budget.max_cost == 0 || cost + job_cost(budget, top) <= budget.max_cost);
            if (!fits && !slice_.empty()) break;
            tris += top.triangles;
            bytes += top.bytes;
            cost += job_cost(budget, top);
            slice_.push_back(top);
            erase_at(0);
            if (!fits) break; // an oversized job goes alone
        }
        last_slice_size_ = static_cast<std::uint32_t>(slice_.size());
        return slice_;
    }
    std::span<const build_job> next_slice(const build_budget& budget, std::uint64_t frame) {
        return next_slice(budget, frame, [](const handle_type&) { return true; });
    }

    // A job of the last slice failed at `frame` (report each failed job once, before the next next_slice), keeping
    // its original age. By kind (see failure_kind_of):
    //   input, fatal  gave_up at once.
    //   other      attempts + 1; requeued, or gave_up once attempts reaches max_attempts.
    //   transient  no attempt used; transient_failures + 1 (and transient_failures_alone + 1 if the last slice held
    //              only this job); backed_off until frame + backoff (see backoff_frames), or gave_up once
    //              transient_failures_alone reaches max_transient_failures (when that is not 0). Shrinks later
    //              slices (shrink_on_transient).
    // A job whose entry was removed and requested again meanwhile (a newer generation of its index is queued or
    // backing off) is dropped (stats().dropped) and answered gave_up, the newer job untouched.
    failure_result report_failure(build_job job, std::uint64_t frame, failure_kind kind = failure_kind::other) {
        const std::uint32_t idx = job.handle.index;
        if (idx < pos_.size() && (pos_[idx].heap != npos || pos_[idx].wait != npos) &&
            pos_[idx].generation != job.handle.generation) {
            ++stats_.dropped;
            return failure_result::gave_up;
        }
        if (kind == failure_kind::input || kind == failure_kind::fatal) {
            ++stats_.gave_up;
            return failure_result::gave_up;
        }
        if (kind == failure_kind::transient) {
            ++job.transient_failures;
            if (last_slice_size_ <= 1) ++job.transient_failures_alone;
            transient_since_slice_ = true;
            if (info_.shrink_on_transient) {
                const std::uint32_t half = std::max<std::uint32_t>(1, last_slice_size_ / 2);
                limit_ = limit_ == 0 ? half : std::min(limit_, half);
            }
            if (info_.max_transient_failures != 0 && job.transient_failures_alone >= info_.max_transient_failures) {
                ++stats_.gave_up;
                return failure_result::gave_up;
            }
            ++stats_.backed_off;
            const std::uint64_t wait = backoff(job.transient_failures);
            if (wait == 0) {
                requeue(job);
            } else {
                RTAS_ASSERT(!contains(job.handle), "report_failure: the job is queued already");
                if (job.handle.index >= pos_.size()) pos_.resize(std::size_t(job.handle.index) + 1);
                pos_[job.handle.index] = position{job.handle.generation, npos, static_cast<std::uint32_t>(waiting_.size())};
                waiting_.push_back(waiting{job, frame + wait});
            }
            return failure_result::backed_off;
        }
        ++job.attempts;
        if (job.attempts >= info_.max_attempts) {
            ++stats_.gave_up;
            return failure_result::gave_up;
        }
        requeue(job);
        return failure_result::requeued;
    }

    // Frames a job waits after its n-th transient failure (n >= 1): backoff_frames * 2^(n-1), at most
    // max_backoff_frames (see build_queue_create_info).
    std::uint64_t backoff(std::uint32_t n) const noexcept {
        const std::uint64_t base = info_.backoff_frames;
        if (base == 0 || n == 0) return 0;
        if (info_.max_backoff_frames == 0) return base;
        const std::uint64_t cap = info_.max_backoff_frames;
        std::uint64_t wait = base;
        for (std::uint32_t k = 1; k < n && wait < cap; ++k) wait *= 2;
        return std::min(wait, cap);
    }

    // Jobs queued or backing off.
    std::size_t size() const noexcept { return heap_.size() + waiting_.size(); }
    bool empty() const noexcept { return heap_.empty() && waiting_.empty(); }
    // Jobs waiting out a backoff.
    std::size_t waiting_count() const noexcept { return waiting_.size(); }
    // The most builds a slice holds after transient failures; 0 when only the budget limits slices.
    std::uint32_t slice_limit() const noexcept { return limit_; }
    void clear() noexcept {
        for (const node& n : heap_) pos_[n.job.handle.index].heap = npos;
        for (const waiting& w : waiting_) pos_[w.job.handle.index].wait = npos;
        heap_.clear();
        waiting_.clear();
        limit_ = 0;
        transient_since_slice_ = false;
    }
    // Counters over the queue's lifetime.
    const build_queue_stats& stats() const noexcept { return stats_; }
    const build_queue_create_info& create_info() const noexcept { return info_; }
    // Effective priority of a queued job at frame (for diagnostics and tests).
    std::int64_t effective_priority(const build_job& j, std::uint64_t frame) const noexcept {
        return frame >= j.enqueued_frame ? std::int64_t(j.priority) + aged(frame - j.enqueued_frame)
                                         : std::int64_t(j.priority) - aged(j.enqueued_frame - frame);
    }

private:
    static constexpr std::uint32_t npos = std::numeric_limits<std::uint32_t>::max();
    struct node {
        build_job job;
        std::int64_t score; // effective priority minus aging * (current frame - base_): constant while queued
        std::uint64_t seq;  // FIFO tie-break
    };
    struct position {
        std::uint32_t generation = 0;
        std::uint32_t heap = npos; // index in heap_, or npos
        std::uint32_t wait = npos; // index in waiting_, or npos
    };
    struct waiting {
        build_job job;
        std::uint64_t ready_frame; // the first frame it may be built again
    };

    static double job_cost(const build_budget& b, const build_job& j) noexcept {
        return b.cost_per_build + b.cost_per_triangle * static_cast<double>(j.triangles);
    }
    // aging_per_frame * frames, saturated at 2^62: a score or priority built from it never overflows int64.
    std::int64_t aged(std::uint64_t frames) const noexcept {
        constexpr std::uint64_t cap = std::uint64_t(1) << 62;
        const std::uint64_t a = info_.aging_per_frame;
        return std::int64_t(a != 0 && frames > cap / a ? cap : std::min(cap, a * frames));
    }
    // Ages relative to base_, so that big frame numbers (timeline values) keep exact scores.
    std::int64_t score(const build_job& j) const noexcept {
        return j.enqueued_frame >= base_ ? std::int64_t(j.priority) - aged(j.enqueued_frame - base_)
                                         : std::int64_t(j.priority) + aged(base_ - j.enqueued_frame);
    }
    static bool before(const node& a, const node& b) noexcept {
        return a.score != b.score ? a.score > b.score : a.seq < b.seq;
    }

    void insert(build_job job, std::uint64_t frame) {
        job.enqueued_frame = frame;
        if (heap_.empty()) base_ = frame; // no stored score depends on the old base
        heap_.push_back(node{job, score(job), seq_++});
        const std::uint32_t at = static_cast<std::uint32_t>(heap_.size() - 1);
        if (job.handle.index >= pos_.size()) pos_.resize(std::size_t(job.handle.index) + 1);
        pos_[job.handle.index] = position{job.handle.generation, at, npos};
        sift_up(at);
    }
    // Back into the heap with its age, attempts and failure counts.
    void requeue(const build_job& job) {
        const std::uint64_t age = job.enqueued_frame;
        insert(job, age);
    }
    void erase_wait(std::uint32_t at) {
        pos_[waiting_[at].job.handle.index].wait = npos;
        if (at + 1 != waiting_.size()) {
            waiting_[at] = waiting_.back();
            pos_[waiting_[at].job.handle.index].wait = at;
        }
        waiting_.pop_back();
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
    std::vector<waiting> waiting_; // unordered; jobs backing off
    std::vector<build_job> slice_;
    std::uint64_t seq_ = 0;
    std::uint64_t frame_ = 0;
    std::uint64_t base_ = 0; // the frame scores are relative to (set when a job enters an empty heap)
    build_queue_stats stats_{};
    std::uint32_t limit_ = 0;          // slice build limit after transient failures (0: none)
    std::uint32_t last_slice_size_ = 0;
    bool transient_since_slice_ = false;
};

} // namespace rtas

#endif // RTAS_BUILD_QUEUE_HPP
