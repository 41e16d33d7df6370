#ifndef RTAS_VULKAN_DEVICE_BUDGETS_HPP
#define RTAS_VULKAN_DEVICE_BUDGETS_HPP

// Budgets that follow the device, for the manager (manager_create_info::device): a GPU-time budget per frame
// (timestamps -> rtas::cost_model -> the slice the build queue hands out), the BLAS cache's byte budget from
// VK_EXT_memory_budget, compaction only where it measurably saves memory, and builds on a second queue. Each is
// opt-in but the compaction advice, which is on: a device whose compaction saves less than
// compaction.min_saving stops building with ALLOW_COMPACTION after the first samples (docs/ARCHITECTURE.md,
// "Budgets that follow the device").
//
//   device_budget_options   the options, each with its defaults
//   device_budget_stats     what the model, the memory budget and the compaction advice say now
//   detail::device_budgets  the manager's part: what begin_frame, pump and abandon_frame call

#include <array>
#include <cstdint>
#include <optional>

#include <vulkan/vulkan_core.h>

#include "rtas/build_queue.hpp"
#include "rtas/compaction_advisor.hpp"
#include "rtas/cost_model.hpp"
#include "rtas/result.hpp"
#include "rtas/vulkan/async_builds.hpp"
#include "rtas/vulkan/blas_types.hpp"
#include "rtas/vulkan/dispatch.hpp"
#include "rtas/vulkan/gpu_timer.hpp"
#include "rtas/vulkan/memory_budget.hpp"

namespace rtas::vk {

struct gpu_time_budget_options {
    // GPU time one frame's BLAS work (compaction copies, refits, builds) may take, in nanoseconds: 2e6 for 2 ms.
    // 0: not timed; the build budget is manager_create_info::budget. Otherwise every pump is timed, and once the
    // build fit has fit.min_samples samples the slice is rtas::time_slice's: this time minus the predicted time of
    // the frame's copies and refits, spent on builds as the model prices them (max_triangles lifted; max_builds
    // and max_bytes as configured). Before that, and while the fit prices builds at 0 (a timer reading 0), the
    // configured budget.
    double frame_ns = 0;
    // The queue family pump's command buffer is submitted to (timestamps need its timestampValidBits > 0; without
    // them nothing is timed and the configured budget stays). With async builds, their family is used as well.
    std::uint32_t queue_family_index = 0;
    // Frames whose timestamps may be pending at once (query sets). 0: frames_in_flight + 2.
    std::uint32_t query_frames = 0;
    // Aim a percentile of the frames at frame_ns, not their mean: the builds get frame_ns / the build fit's
    // ratio_quantile() (fit.quantile, default the 95th percentile of measured / predicted; at least 1) minus the
    // frame's other work (rtas::time_slice). false: frame_ns minus the other work, the mean aimed at the budget.
    bool aim_quantile = true;
    cost_fit_create_info fit{};
};

struct device_budget_options {
    gpu_time_budget_options gpu_time{};
    memory_budget_options memory{};
    // Learn whether compaction pays (rtas::compaction_advisor) and stop asking for it where it does not.
    // false: every static mesh is built with ALLOW_COMPACTION (while manager_create_info::compaction).
    bool learn_compaction = true;
    compaction_advisor_create_info compaction{};
    async_build_options async{};
};

// What the device budgets say now. Plain snapshot (basic_manager::device_stats()).
struct device_budget_stats {
    bool timed = false;                           // a time budget is set and timestamps are available
    std::array<linear_cost, work_kind_count> estimate{}; // nanoseconds per item and per unit (build, refit, copy)
    std::array<std::uint64_t, work_kind_count> samples{};
    std::array<bool, work_kind_count> ready{};
    std::array<double, work_kind_count> spread{};       // relative prediction error (rtas::cost_fit::spread)
    std::array<double, work_kind_count> ratio_quantile{}; // measured / predicted at fit.quantile (the headroom)
    gpu_timer_stats timer{};
    build_budget last_budget{};                   // the budget the last pump sliced with
    double last_predicted_ns = 0;                 // the model's prediction of the last pump's BLAS work
    bool memory_budget = false;                   // the byte budget follows VK_EXT_memory_budget
    memory_budget_reading memory{};               // the last reading (zero without one)
    std::uint64_t byte_budget = 0;                // the byte budget set from it (0 until set)
    bool compaction_enabled = true;               // the advice: builds ask for compaction
    double compaction_saving = 0;                 // measured 1 - compacted / original
    std::uint64_t compaction_samples = 0;         // compacted sizes read
    std::uint64_t builds_without_compaction = 0;  // static builds that did not ask, compaction being off
};

namespace detail {

// The manager's device budgets. Plain value once created (moves with the manager's state).
class device_budgets {
public:
    static result<device_budgets> create(const dispatch& d, const device_budget_options& o, std::uint32_t frames_in_flight) {
        device_budgets b;
        b.options_ = o;
        b.model_ = cost_model(o.gpu_time.fit);
        b.advisor_ = compaction_advisor(o.compaction);
        b.memory_ = device_memory_budget::create(d, o.memory);
        if (o.gpu_time.frame_ns > 0) {
            gpu_timer_create_info ti;
            ti.queue_family_index = o.gpu_time.queue_family_index;
            if (o.async.enabled) ti.second_queue_family_index = o.async.build_queue_family;
            ti.frames = o.gpu_time.query_frames != 0 ? o.gpu_time.query_frames : frames_in_flight + 2;
            auto t = gpu_timer::create(d, ti);
            if (!t) return std::move(t).error();
            b.timer_.emplace(std::move(*t));
        }
        return b;
    }

    // begin_frame, before the cache policy runs: reads the completed frames' timestamps into the model, and sets
    // the policy's byte_budget from the device's memory budget (only for a policy with that member). Answers the
    // timestamp read's failure (a lost device), if any: the frames whose reads failed are dropped, not retried.
    template <class Cache>
    std::optional<error> begin_frame(std::uint64_t completed, Cache& cache) {
        std::optional<error> timer_error;
        if (timing())
            if (auto r = timer_->collect(completed, model_); !r) timer_error = std::move(r).error();
        if constexpr (requires { cache.policy().byte_budget = std::uint64_t{}; }) {
            if (!memory_.active()) return timer_error;
            const auto reading = memory_.read();
            if (!reading) return timer_error;
            last_reading_ = *reading;
            byte_budget_ = reading->byte_budget(cache.resident_bytes(), memory_.options().fraction);
            cache.policy().byte_budget = byte_budget_;
        } else {
            (void)cache;
        }
        return timer_error;
    }
    void abandon(std::uint64_t frame) noexcept {
        if (timer_) timer_->abandon(frame);
    }

    bool timing() const noexcept { return timer_ && timer_->available(); }
    // Around one phase of pump (no-ops while not timing).
    void begin_phase(VkCommandBuffer cmd, std::uint64_t frame, work_kind k) {
        if (timing()) timer_->begin(cmd, frame, k);
    }
    void end_phase(VkCommandBuffer cmd, std::uint64_t frame, work_kind k, double items, double units) {
        if (timing()) timer_->end(cmd, frame, k, items, units);
        last_predicted_ns_ += model_.predict(k, items, units);
    }
    void start_pump() noexcept { last_predicted_ns_ = 0; }

    // The budget for this pump's builds: rtas::time_slice over what the frame's copies and refits are predicted
    // to take (recorded already: end_phase summed them), or `configured` while not timing.
    build_budget slice_budget(const build_budget& configured) {
        const double headroom = options_.gpu_time.aim_quantile ? model_.fit(work_kind::build).ratio_quantile() : 1.0;
        last_budget_ = timing() ? time_slice(model_, options_.gpu_time.frame_ns, last_predicted_ns_, configured, headroom)
                                : configured;
        return last_budget_;
    }

    // Whether the next static build asks for compaction (the advice; always while learn_compaction is off).
    bool want_compaction() { return !options_.learn_compaction || advisor_.next_build(); }
    void on_compactions(const blas_compaction_report& r) {
        advisor_.add_sum(r.queried, r.queried_bytes_before, r.queried_bytes_after);
    }

    const async_build_options& async() const noexcept { return options_.async; }
    const cost_model& model() const noexcept { return model_; }
    const compaction_advisor& advisor() const noexcept { return advisor_; }

    device_budget_stats stats() const noexcept {
        device_budget_stats s;
        s.timed = timing();
        for (std::size_t k = 0; k < work_kind_count; ++k) {
            s.estimate[k] = model_.estimate(work_kind(k));
            s.samples[k] = model_.fit(work_kind(k)).samples();
            s.ready[k] = model_.ready(work_kind(k));
            s.spread[k] = model_.fit(work_kind(k)).spread();
            s.ratio_quantile[k] = model_.fit(work_kind(k)).ratio_quantile();
        }
        if (timer_) s.timer = timer_->stats();
        s.last_budget = last_budget_;
        s.last_predicted_ns = last_predicted_ns_;
        s.memory_budget = memory_.active();
        s.memory = last_reading_;
        s.byte_budget = byte_budget_;
        s.compaction_enabled = !options_.learn_compaction || advisor_.enabled();
        s.compaction_saving = advisor_.saving();
        s.compaction_samples = advisor_.samples();
        s.builds_without_compaction = advisor_.builds_without();
        return s;
    }

private:
    device_budget_options options_{};
    cost_model model_{};
    compaction_advisor advisor_{};
    device_memory_budget memory_{};
    std::optional<gpu_timer> timer_;
    build_budget last_budget_{};
    double last_predicted_ns_ = 0;
    memory_budget_reading last_reading_{};
    std::uint64_t byte_budget_ = 0;
};

} // namespace detail
} // namespace rtas::vk

#endif // RTAS_VULKAN_DEVICE_BUDGETS_HPP
