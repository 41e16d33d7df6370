#ifndef RTAS_COST_MODEL_HPP
#define RTAS_COST_MODEL_HPP

// A per-device model of what BLAS work costs, fitted online from measured times, and the build budget it turns a
// time budget into. Pure arithmetic: no Vulkan, no clock; the Vulkan layer feeds it GPU timestamps
// (rtas/vulkan/gpu_timer.hpp), a test feeds it numbers.
//
//   linear_cost      time = per_item * items + per_unit * units (items: builds, refits or copies; units: their
//                    triangles, or for copies their bytes)
//   cost_fit         one kind's fit: exponentially weighted least squares over (items, units, time) samples
//   cost_model       three fits, one per work_kind (builds, refits, compaction copies)
//   time_slice       the build_budget that spends what is left of a frame's time budget on builds
//
// Each sample is one frame's phase: how many items it recorded, their units, and the time it took. The fit keeps
// five weighted sums (decayed by `decay` at each sample, so it follows a device whose costs drift, e.g. a clock
// change) and solves the 2x2 normal equations; a coefficient that comes out negative is pinned at 0 and the other
// refit alone; samples along one line (every build the same size) fit per_unit alone. Once ready, each sample is
// first predicted with the coefficients before it: the decayed mean square of the relative error (measured /
// predicted - 1, clamped to [-1, 3] so that one stall does not dominate) is the fit's spread, and an online
// estimate of a quantile of measured / predicted (stochastic approximation: up by step x quantile when a ratio
// lands above it, down by step x (1 - quantile) otherwise) is the headroom time_slice divides the budget by, so
// that the frames' times, heavy tails included, land within the budget at that quantile. O(1) per sample, no
// allocation. Not thread-safe.

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>

#include "rtas/build_queue.hpp"

namespace rtas {

// What one kind of work costs: per_item (fixed cost of each build, refit or copy) plus per_unit (per triangle, or
// per byte for copies), in the sample's time unit (the Vulkan layer uses nanoseconds).
struct linear_cost {
    double per_item = 0;
    double per_unit = 0;
    constexpr double predict(double items, double units) const noexcept { return per_item * items + per_unit * units; }
};

// The kinds of BLAS work the model tells apart; each has its own fit. A copy's units are bytes (of the source).
enum class work_kind : std::uint8_t { build, refit, compaction };
inline constexpr std::size_t work_kind_count = 3;

struct cost_fit_create_info {
    // Weight kept by the older samples at each new one: 1 keeps all (a plain least-squares fit), 0.95 forgets with
    // a time constant of about 20 samples. In (0, 1].
    double decay = 0.95;
    // Samples before estimate() is trusted (ready()).
    std::uint32_t min_samples = 4;
    // The quantile of measured / predicted that ratio_quantile() tracks, in (0, 1), and its relative step.
    double quantile = 0.95;
    double quantile_step = 0.05;
};

// One kind's fit. add() a sample per frame in which that kind ran; estimate() answers the current coefficients.
class cost_fit {
public:
    explicit constexpr cost_fit(const cost_fit_create_info& info = {}) noexcept : info_(info) {}

    // One frame's phase: `items` of this kind with `units` in all took `time`. Samples with no items, a negative or
    // non-finite time, or values so large that the fit's sums of their products would overflow (one bogus sample
    // would otherwise pin a coefficient at 0 for good) are ignored (false).
    constexpr bool add(double items, double units, double time) noexcept {
        if (!(items > 0) || !(time >= 0) || !(time < 1e300) || !(units >= 0) || !(units < 1e300)) return false;
        const double k = info_.decay;
        const double sii = sii_ * k + items * items, siu = siu_ * k + items * units, suu = suu_ * k + units * units,
                     sit = sit_ * k + items * time, sut = sut_ * k + units * time;
        constexpr double max = std::numeric_limits<double>::max();
        if (!(sii <= max && siu <= max && suu <= max && sit <= max && sut <= max)) return false;
        if (ready()) { // out of sample: the error of the prediction made before this sample
            const double predicted = est_.predict(items, units);
            if (predicted > 0) {
                const double r = std::clamp(time / predicted - 1.0, -1.0, 3.0);
                var_ = var_ * k + (1 - k) * r * r;
                ++checked_;
                const double ratio = time / predicted;
                q_ *= ratio > q_ ? 1 + info_.quantile_step * info_.quantile : 1 - info_.quantile_step * (1 - info_.quantile);
                q_ = std::clamp(q_, 0.1, 10.0);
            }
        }
        sii_ = sii;
        siu_ = siu;
        suu_ = suu;
        sit_ = sit;
        sut_ = sut;
        ++samples_;
        solve();
        return true;
    }
    // The current coefficients (zero before the first sample).
    constexpr const linear_cost& estimate() const noexcept { return est_; }
    constexpr std::uint64_t samples() const noexcept { return samples_; }
    // The root of the decayed mean square relative prediction error (0.1: predictions are off by about 10%); 0 until
    // a sample after ready() was predicted.
    // The tracked quantile of measured / predicted (1 until a sample after ready() was predicted; within [0.1, 10]).
    constexpr double ratio_quantile() const noexcept { return q_; }
    double spread() const noexcept { return checked_ == 0 ? 0.0 : std::sqrt(var_ / (1 - std::pow(info_.decay, double(checked_)) + 1e-300)); }
    // At least min_samples samples: estimate() may be used for budgets.
    constexpr bool ready() const noexcept { return samples_ >= info_.min_samples; }
    constexpr void reset() noexcept { *this = cost_fit(info_); }

private:
    constexpr void solve() noexcept {
        const double det = sii_ * suu_ - siu_ * siu_;
        // Relative to the sums' scale: near 0 when every sample has the same units per item (one line).
        const bool along_one_line = !(det > 1e-9 * sii_ * suu_);
        if (!along_one_line) {
            const double a = (sit_ * suu_ - sut_ * siu_) / det;
            const double b = (sut_ * sii_ - sit_ * siu_) / det;
            if (a >= 0 && b >= 0) {
                est_ = {a, b};
                return;
            }
            if (a < 0 && suu_ > 0) {
                est_ = {0, sut_ > 0 ? sut_ / suu_ : 0};
                return;
            }
            est_ = {sit_ > 0 ? sit_ / sii_ : 0, 0};
            return;
        }
        // One line: any split of the cost predicts the same along it; per unit, unless there are no units.
        if (suu_ > 0) est_ = {0, sut_ > 0 ? sut_ / suu_ : 0};
        else est_ = {sit_ > 0 ? sit_ / sii_ : 0, 0};
    }

    cost_fit_create_info info_;
    double sii_ = 0, siu_ = 0, suu_ = 0, sit_ = 0, sut_ = 0;
    double var_ = 0; // decayed mean square relative error, weights (1 - decay) each
    double q_ = 1;   // the tracked quantile of measured / predicted
    std::uint64_t samples_ = 0;
    std::uint64_t checked_ = 0;
    linear_cost est_{};
};

// One fit per work_kind.
class cost_model {
public:
    explicit constexpr cost_model(const cost_fit_create_info& info = {}) noexcept
        : fits_{cost_fit(info), cost_fit(info), cost_fit(info)} {}

    constexpr bool add(work_kind kind, double items, double units, double time) noexcept {
        return fits_[index(kind)].add(items, units, time);
    }
    constexpr const cost_fit& fit(work_kind kind) const noexcept { return fits_[index(kind)]; }
    constexpr const linear_cost& estimate(work_kind kind) const noexcept { return fit(kind).estimate(); }
    constexpr bool ready(work_kind kind) const noexcept { return fit(kind).ready(); }
    // The predicted time of `items` of `kind` with `units` in all; 0 while that kind has no samples.
    constexpr double predict(work_kind kind, double items, double units) const noexcept {
        return estimate(kind).predict(items, units);
    }

private:
    static constexpr std::size_t index(work_kind k) noexcept { return static_cast<std::size_t>(k); }
    cost_fit fits_[work_kind_count];
};

// The build budget for a frame with `frame_budget` time in all, of which `spent` is predicted for work already
// recorded (compaction copies, refits). Until the build fit is ready, and while it predicts no cost at all (a timer
// that reads 0): `configured` unchanged (the model starts from the triangle/byte budget; a free build would lift
// every limit but max_builds). Then: `configured` with max_triangles lifted (time takes its place) and the cost limit
// set to what is left of frame_budget / headroom (1: aim the predicted mean at the budget; the build fit's
// ratio_quantile(): aim that quantile of the frames at it), at least 1: the queue's first job still goes alone, so
// a frame whose budget other work used up builds one job; costed by the build fit. max_builds and max_bytes stay
// as configured.
constexpr build_budget time_slice(const cost_model& model, double frame_budget, double spent,
                                  const build_budget& configured, double headroom = 1) noexcept {
    if (!model.ready(work_kind::build) || !(frame_budget > 0)) return configured;
    const linear_cost c = model.estimate(work_kind::build);
    constexpr double max = std::numeric_limits<double>::max();
    const bool finite = c.per_item >= 0 && c.per_item <= max && c.per_unit >= 0 && c.per_unit <= max;
    if (!finite || !(c.per_item > 0 || c.per_unit > 0)) return configured;
    build_budget b = configured;
    const double left = frame_budget / (headroom > 1 ? headroom : 1) - spent;
    b.max_triangles = 0;
    b.max_cost = left > 1 ? left : 1;
    b.cost_per_build = c.per_item;
    b.cost_per_triangle = c.per_unit;
    return b;
}

} // namespace rtas

#endif // RTAS_COST_MODEL_HPP
