// shaders/hello.comp's 4x4 grid of rays over the manager's TLAS, shared by hello and custom_allocator: the TLAS at
// set 0 binding 1, one host-visible buffer of 16 (t, custom index) hits per frame in flight at binding 2.
#pragma once

#include <cstdint>
#include <span>
#include <vector>

#include "compute_pass.hpp"
#include "example_context.hpp"

namespace example {

class hello_trace {
public:
    hello_trace(const context& ctx, std::span<const std::uint32_t> spirv)
        : ctx_(ctx), pass_(ctx.device, ctx.frames_in_flight, spirv, 1, storage_bindings, 0) {
        for (std::uint32_t s = 0; s < ctx.frames_in_flight; ++s) {
            hits_.push_back(ctx.make_buffer(16 * 8, VK_BUFFER_USAGE_STORAGE_BUFFER_BIT, true));
            pass_.write_buffer(s, 2, hits_.back());
        }
    }
    hello_trace(const hello_trace&) = delete;
    hello_trace& operator=(const hello_trace&) = delete;

    // Frame f: binds the TLAS the manager built this frame (its per-frame set) and traces into f's buffer.
    template <class Manager>
    void record(VkCommandBuffer cmd, const Manager& rt, std::uint64_t f) {
        const auto slot = static_cast<std::uint32_t>(f % ctx_.frames_in_flight);
        if (auto w = rt.write_descriptor(pass_.sets[slot], 1); !w) fail(w.error().message);
        pass_.dispatch(cmd, slot, nullptr, 0, 1);
    }
    // Frame f's hits, (t, custom index) per ray in row-major order (t < 0: a miss). Read once f's fence was waited on.
    const float* hits(std::uint64_t f) const { return static_cast<const float*>(hits_[f % ctx_.frames_in_flight].mapped); }

    void destroy() {
        pass_.destroy();
        for (auto& b : hits_) ctx_.destroy(b);
        hits_.clear();
    }

private:
    static constexpr std::uint32_t storage_bindings[] = {2};
    const context& ctx_;
    compute_pass pass_;
    std::vector<buffer> hits_;
};

} // namespace example
