// Allocator-level fault injection: rtas::vk::block_allocator underneath, and the N-th allocate() or flush() call
// (counted while armed) fails out of device memory, for `count` calls. It reaches what the Vulkan-level injection
// of test_geometry.hpp cannot: sub-allocations from existing blocks and flushes of coherent memory make no fallible
// Vulkan call. Use it as a manager's Allocator (basic_manager<Policy, faulty_allocator>), which then owns it.
#ifndef RTAS_TEST_FAULTY_ALLOCATOR_HPP
#define RTAS_TEST_FAULTY_ALLOCATOR_HPP

#include <rtas/vulkan/block_allocator.hpp>

#include <optional>
#include <utility>

namespace rtas_test {

struct allocator_faults {
    bool armed = false;
    int calls = 0;    // allocate() and flush() calls while armed
    int nth = 0;      // 1-based; 0: none fails
    int count = 1;    // how many from the nth on
    int injected = 0; // failures returned
};
inline allocator_faults& allocator_fault_state() {
    static allocator_faults f;
    return f;
}

class faulty_allocator {
public:
    static rtas::result<faulty_allocator> create(const rtas::vk::dispatch& d, const rtas::vk::block_allocator_create_info& info) {
        auto b = rtas::vk::block_allocator::create(d, info);
        if (!b) return std::move(b).error();
        faulty_allocator f;
        f.inner_.emplace(std::move(*b));
        return f;
    }
    rtas::result<rtas::vk::allocation> allocate(const rtas::vk::allocation_request& r) {
        if (hit()) return rtas::make_error(rtas::errc::out_of_device_memory, "injected allocate failure");
        return inner_->allocate(r);
    }
    void free(const rtas::vk::allocation& a) { inner_->free(a); }
    rtas::result<void> flush(const rtas::vk::allocation& a, VkDeviceSize offset, VkDeviceSize size) {
        if (hit()) return rtas::make_error(rtas::errc::out_of_device_memory, "injected flush failure");
        return inner_->flush(a, offset, size);
    }

private:
    static bool hit() {
        allocator_faults& f = allocator_fault_state();
        if (!f.armed) return false;
        ++f.calls;
        if (f.nth != 0 && f.calls >= f.nth && f.calls < f.nth + f.count) {
            ++f.injected;
            return true;
        }
        return false;
    }
    std::optional<rtas::vk::block_allocator> inner_;
};

} // namespace rtas_test

#endif // RTAS_TEST_FAULTY_ALLOCATOR_HPP
