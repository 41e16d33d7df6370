// The fault sweeps' driver: every fallible call of a scenario fails in turn. For n = 1, 2, ... it arms the
// injection (`burst` calls failing from the n-th), runs the scenario, lifts the injection and hands the result to
// `check`, until a run made fewer than n calls while armed: every call has then been failed once.
//   - Vulkan level: counting_dispatch (test_geometry.hpp) returns `code` instead of calling the driver; with
//     `sticky`, every later call too (a lost device never comes back).
//   - Allocator level (code == allocator_level): faulty_allocator's allocate() and flush() fail out of device
//     memory, reaching sub-allocations and flushes that make no fallible Vulkan call. The scenario's manager must
//     use faulty_allocator for this level.
#ifndef RTAS_TEST_FAULT_SWEEP_HPP
#define RTAS_TEST_FAULT_SWEEP_HPP

#include "support/faulty_allocator.hpp"
#include "support/test_geometry.hpp"

namespace rtas_test {

inline constexpr VkResult allocator_level = VK_RESULT_MAX_ENUM;

struct fault_plan {
    VkResult code = VK_ERROR_OUT_OF_DEVICE_MEMORY; // or allocator_level
    int burst = 1;                                 // consecutive calls failing from the n-th
    bool sticky = false;                           // Vulkan level: every call after the n-th fails too
};

// Both levels off.
inline void clear_all_faults() {
    counts().clear_faults();
    allocator_fault_state() = {};
}

// run() -> R; armed(const R&) -> int: the fallible calls the run made while armed (the scenario reads them when it
// lifts the faults, or at its end); check(const R&, int n). Returns the number of runs that failed a call.
template <class Run, class Armed, class Check>
int sweep_each_call(const fault_plan& plan, Run&& run, Armed&& armed, Check&& check) {
    int n = 1;
    for (;; ++n) {
        clear_all_faults();
        if (plan.code == allocator_level) {
            allocator_fault_state() = {.armed = true, .nth = n, .count = plan.burst};
        } else {
            call_counts& c = counts();
            c.fail_nth = n;
            c.fail_count = plan.burst;
            c.fail_result = plan.code;
            c.fail_sticky = plan.sticky;
        }
        const auto r = run();
        clear_all_faults();
        if (armed(r) < n) break; // this run never reached call n
        check(r, n);
    }
    return n - 1;
}

// What a scenario reports as its armed call count: the level that was armed.
inline int armed_calls_now() {
    return allocator_fault_state().armed ? allocator_fault_state().calls : counts().fallible_calls;
}

} // namespace rtas_test

#endif // RTAS_TEST_FAULT_SWEEP_HPP
